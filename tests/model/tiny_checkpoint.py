"""A tiny untrained network's architecture and checkpoint meta, shared by the checkpoint and export tests."""

MODEL_CONFIG = {"backbone": "mobilenetv3_small_100", "num_classes": 2, "num_views": 5, "num_inplanes": 3,
                "image_size": 64}
LMO_K = [[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]]  # 640 x 480


def tiny_meta(obj_ids, dataset_root) -> dict:
    """Checkpoint meta of ``MODEL_CONFIG`` (level-1 views, 3 in-plane bins) for two objects of ``dataset_root``."""
    return {"obj_ids": list(obj_ids), "view_level": 1, "hemisphere": True, "inplane_min_deg": -30.0,
            "inplane_max_deg": 30.0, "inplane_step_deg": 30.0, "image_size": 64, "K": LMO_K, "width": 640,
            "height": 480, "dataset_root": str(dataset_root)}
