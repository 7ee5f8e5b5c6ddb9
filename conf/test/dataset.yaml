# After training, test the best checkpoint on the dataset's own test split (conf/dataset/: test_split, the real
# frames): detect (the infer group), refine (the refine group), evaluate; <run>/test/ holds results.csv,
# overlays and the eval/ tables. An experiment picks it (defaults: - /test: dataset); train.yaml's test: null
# skips the stage.
root: ${data.root}
split: ${dataset.test_split}
