"""The pure core: numpy + OpenCV only (geometry, boxes, crops, peak decoding, viewpoint, keypoint ids, metrics).

Nothing here imports ROS, rosbags, onnxruntime or torch, nor any other layer of the package
(test/core/test_import_contract.py keeps it so).
"""
