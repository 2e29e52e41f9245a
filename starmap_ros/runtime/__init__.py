"""The runtime: the model's interface, the ONNX Runtime session, the pipeline and the input gate. No ROS.

It uses ``starmap_ros.core`` only; the shells (``ros/``, ``bag/``) and ``training/`` use it
(test/core/test_import_contract.py keeps the arrows pointing one way).
"""
