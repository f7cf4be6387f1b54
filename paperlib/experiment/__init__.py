"""What one run is: the profiles, the fine-tuning methods of Table 3.1, and the training loop both phases share."""
