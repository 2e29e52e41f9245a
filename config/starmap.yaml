# Parameters of starmap_node (starmap_ros/ros/parameters.py declares them with descriptions and ranges; a test
# checks that this file and the declarations agree). Floats must be written with a decimal point.
# read-only = fixed at start; the others may change at run time (`ros2 param set`) from the next frame on.
/**/starmap_node:
  ros__parameters:
    # --- structural (read-only) ---
    model_path: ""              # StarMap .onnx; "" = the shipped models/starmap_default.onnx (package / share)
    precision: "fp32"           # fp32 (model_path) | int8 (int8_model_path: static INT8, faster on heavy presets)
    int8_model_path: ""         # INT8 .onnx for precision int8; "" = model_path's file with the suffix _int8.onnx
    input_size: 0               # crop side px; 0 = the model's (otherwise must equal it)
    threads: 2                  # ONNX Runtime intra-op threads
    flip_test: false            # also run the mirrored crop and average (about 2x model time)
    detections_type: "vision_msgs"  # vision_msgs (Detection2DArray) | box_table (PointCloud2) | none (whole image)
    sync_slop: 0.05             # s, largest image/detections stamp difference paired (0 = exact only)
    sync_queue_size: 10         # messages kept per input while waiting for a partner
    image_transport: "raw"      # raw (sensor_msgs/Image on image) | compressed (CompressedImage on <image>/compressed)
    use_camera_info: false      # subscribe camera_info: perspective-correct crops + the pose position ray
    diagnostics_period: 1.0     # s between /diagnostics messages
    # --- decoding (run time) ---
    peak_threshold: 0.05        # starmap value a peak must exceed (paper: 0.05)
    crop_scale: 1.5             # crop side / longer box side (paper: 1.5)
    max_detections: 20          # boxes per frame, highest scores first
    min_box_size: 4.0           # px, boxes with a shorter longer side are rejected
    min_keypoints: 3            # keypoints needed for an orientation
    solver: "depth"             # depth (similarity with the depth channel) | pnp (weak perspective)
    depth_weight: 0.3           # depth solver refinement: depth residual weight vs u, v; 1 = closed-form fit only
    refine_max_deg: 180.0       # degrees the refined rotation may move from the closed-form one; 0 = no refinement
    keypoint_id_max_distance: 0.0  # canonical units; 0 = always the nearest template keypoint
    max_peaks: 0                # highest peaks kept per object; 0 = all
    class_names: ""             # "chair,car,...": integer class id i -> i-th category name; "" = ids are names
    object_sizes: ""            # "car=4.2,chair=0.9" metres, metric positions with use_camera_info
    assumed_hfov_deg: 0.0       # without camera_info: assumed horizontal FOV (deg) for perspective crops; 0 = off
    # --- outputs (run time) ---
    publish_markers: false      # build ~/markers even without subscribers
    publish_debug_image: false  # build ~/debug_image even without subscribers
    publish_tf: false           # read-only: one TF frame per object on /tf (needs tf2_msgs)
    tf_prefix: "starmap_"       # TF frame names <tf_prefix><category>_<id or index>
    # --- confidence and temporal filtering (run time, except confidence_path) ---
    confidence_path: ""         # read-only: confidence model JSON; "" = <model stem>.confidence.json beside the model
    min_confidence: 0.0         # 0..1: estimates with P(error < 30 deg) below it become "no estimate"; 0 = none hidden
    temporal_filter: "none"     # none (raw orientations) | so3 (per-track SO(3) filter, tracks by id or box overlap)
    track_timeout: 1.0          # s (image stamps) without a detection before a track is dropped
    filter_gain: 0.3            # so3: step toward a confidence-1 measurement per frame, (0, 1]; 1 = no smoothing
    filter_gate_deg: 30.0       # so3: deg, measurements further from the filtered orientation are held back
    filter_jump_frames: 3       # so3: consistent held-back frames after which the jump is accepted (a real turn)
    filter_follow_deg: 30.0     # so3: deg, a change this large is followed fully (gain rises with it); 0 = off
    filter_velocity_gain: 0.05  # so3: [0, 0.99], angular-velocity estimate's gain (follows steady turns); 0 = off
