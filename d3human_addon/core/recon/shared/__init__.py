"""What both stages share: the sequence decoded once (targets.py), the motion refiner
(pose.py), the final losses and preview images (reports.py)."""
