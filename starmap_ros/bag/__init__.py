"""Bag tools on rosbags (no ros2 bag needed): ``starmap-bag run | eval | tune | play | info``.

``reader`` opens a bag directory or storage file, ``writer`` writes mcap / sqlite3 atomically, ``frames``
pairs images and detections as the node does, ``run`` / ``evaluate`` / ``tune`` / ``play`` are the commands,
``report`` and ``demo_report`` write Markdown, JSON and plots, ``cli`` is the command line.
"""
