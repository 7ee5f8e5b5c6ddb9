# Kornia photometric augmentation on the training device (no geometric op: labels stay valid).
# Each op is applied to each image with its probability *_p (0 turns it off).
_target_: ssd6d.data.augment.PhotometricAugment
brightness: 0.2
brightness_p: 0.8
contrast: 0.3
contrast_p: 0.8
saturation: 0.3
saturation_p: 0.8
hue: 0.02
hue_p: 0.5
gamma: 0.3                 # x -> x^g, g in [0.7, 1.3]: the camera's response curve
gamma_p: 0.5
blur_sigma: [0.1, 1.5]
blur_kernel: 5
blur_p: 0.3
motion_blur_kernel: 5      # pixels (odd), in a random direction
motion_blur_p: 0.1
noise_std: 0.02
noise_p: 0.5
jpeg_quality: [30, 95]     # JPEG quality range (1..100, lower = stronger block artefacts), applied last
jpeg_p: 0.3
chosen_only: true          # each op runs on the images it is applied to only (Kornia runs it on the whole batch and
                           # keeps each image's result by the probability: the same draws' distribution at 30 % more cost)
