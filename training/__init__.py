"""Training side of starmap_ros (torch): data, targets, the Hourglass network, training, evaluation, export.

It imports the runtime core from ``starmap_ros`` so that evaluation decodes exactly as the node does; the
runtime never imports this package.
"""
