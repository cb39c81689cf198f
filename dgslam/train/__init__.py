"""Training the front end's update operator (issue 16; in progress): ground-truth flow between frames
(``ground_truth.py``)."""
