"""The model-facing view of a scenario: lane crops, feature arrays and the dataset."""
