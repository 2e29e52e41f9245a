"""The node's inference side: a worker thread that runs the pipeline on the newest paired frame.

The input callbacks only ``submit`` a pair (image message, detections message or None) into a
``LatestFrameSlot``; a frame waiting there when a newer one comes is replaced and counted "frame_replaced"
(inference slower than the input). The worker thread takes the newest frame, converts the messages, runs the
pipeline (ONNX Runtime releases the GIL, so the executor stays live meanwhile), refines the result (the
node's one ``runtime.refine.FrameRefiner``: confidence, covariance, tracks, temporal filter, min_confidence,
with the image's header stamp) and publishes the refined frame on every output. ``in_flight``
counts the images in the slot or in the worker, for the node's pending_images figure.

Per-frame drops: "bad_image" / "bad_detections" (the message cannot be read: a raw or compressed image that
does not decode, with the codec's reason in the error), "box_<reason>" (boxes the pipeline rejected),
"frame_failed" (anything else raised: the node survives any single frame). A frame whose CameraInfo cannot be
used is still processed, with the affine crop, and counted "camera_info_fallback_<reason>" (``camera``).
"""

from __future__ import annotations

import threading

from starmap_ros.core.intrinsics import IntrinsicsError
from starmap_ros.ros.camera import AFFINE_NOTE, FALLBACK_PREFIX, MISSING, FrameCamera
from starmap_ros.ros.image_codec import compressed_image_to_array, image_to_array
from starmap_ros.ros.result_messages import PinholeCamera
from starmap_ros.runtime.frame_slot import LatestFrameSlot
from starmap_ros.runtime.input_gate import stamp_to_ns


class FrameProcessor:
    """One paired frame from messages to published results.

    pipeline: StarMapPipeline; boxes_from: detections message -> Boxes; publishers: ResultPublishers;
    reporter: Reporter; settings and now_ns: callables giving the current NodeSettings and the node clock's
    time in ns; cameras: the ``camera.CameraSource`` (latest CameraInfo, assumed field of view) that decides
    each frame's crop (perspective or affine) and position camera; refiner: the stream's FrameRefiner (its
    settings follow the parameters: ``set_config`` here in the worker, so a change applies from the next
    frame and never in the middle of one).
    """

    def __init__(self, pipeline, boxes_from, publishers, reporter, settings, cameras, now_ns, refiner):
        self.pipeline, self.boxes_from, self.publishers = pipeline, boxes_from, publishers
        self.reporter, self.settings, self.cameras, self.now_ns = reporter, settings, cameras, now_ns
        self.refiner = refiner
        self._refined_with = None  # the NodeSettings the refiner's config was last taken from
        self._affine_noted = False

    def __call__(self, image_msg, detections_msg) -> None:
        settings = self.settings()  # one snapshot per frame: a parameter change applies from the next one
        decode = compressed_image_to_array if settings.image_transport == "compressed" else image_to_array
        try:
            image = decode(image_msg)
        except ValueError as error:  # the codec's text names the problem (ImageConversionError.reason codes it)
            self.reporter.error("bad_image", f"image rejected: {error}")
            return
        boxes = None
        if detections_msg is not None:
            try:
                boxes = self.boxes_from(detections_msg)
            except ValueError as error:
                self.reporter.error("bad_detections", f"detections rejected: {error}")
                return
        self.pipeline.class_names = settings.class_name_map
        frame, camera = self._process(image, boxes, settings)
        header = image_msg.header
        frame = self._refine(frame, boxes, stamp_to_ns(header.stamp), settings)
        stats = self.reporter.stats
        for reason, count in frame.dropped.items():
            stats.dropped("box_" + reason, count)
        if frame.non_finite_crops:
            self.reporter.error("non_finite_output",
                                f"the model's output holds NaN or inf for {frame.non_finite_crops} of "
                                f"{len(frame.objects)} object(s); those values are ignored, but the model is "
                                f"broken (re-export it, check quantisation)", count=False)
        self.publishers.publish(image, header, frame, settings, camera, boxes)
        latency_ms = (self.now_ns() - stamp_to_ns(header.stamp)) / 1e6
        stats.frame(len(frame.objects), frame.num_estimates, frame.timing.model_ms, latency_ms,
                    frame.low_confidence)

    def _refine(self, frame, boxes, stamp_ns: int, settings):
        """The refined frame; first the refiner takes the settings' RefineConfig if the parameters changed."""
        if settings is not self._refined_with:
            config = settings.refine_config()
            if config != self.refiner.config:
                self.refiner.set_config(config)
            self._refined_with = settings
        return self.refiner.refine(frame, boxes, stamp_ns)

    def _process(self, image, boxes, settings):
        """(FrameResult, PinholeCamera): perspective crops with the frame's intrinsics where there are some,
        else (or after a counted fallback) the affine crop."""
        choice = self.cameras.for_image(image.shape, settings.assumed_hfov_deg)
        if choice.fallback == MISSING:
            self.reporter.warn(FALLBACK_PREFIX + MISSING, choice.error)
        elif choice.fallback is not None:
            self.reporter.error(FALLBACK_PREFIX + choice.fallback,
                                f"{choice.error}; falling back to the affine crop")
        config = settings.decode_config()
        if choice.intrinsics is not None:
            try:
                return self.pipeline.process(image, boxes, config, intrinsics=choice.intrinsics), choice.camera
            except IntrinsicsError as error:
                self.reporter.error(FALLBACK_PREFIX + error.reason, f"{error}; falling back to the affine crop")
                choice = FrameCamera(None, PinholeCamera.assumed(image.shape), error.reason, str(error))
        elif choice.fallback is None and not self._affine_noted:
            self._affine_noted = True
            self.reporter.logger.info(AFFINE_NOTE)
        return self.pipeline.process(image, boxes, config), choice.camera


class InferenceWorker:
    """The worker thread. process(image_msg, detections_msg) handles one frame (a FrameProcessor);
    reporter: Reporter (drop counts); running: callable, False once ROS is shutting down."""

    def __init__(self, process, reporter, running):
        self._process, self._reporter, self._running = process, reporter, running
        self._slot = LatestFrameSlot()
        self._in_flight = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._work, name="starmap_inference", daemon=True)
        self._thread.start()

    @property
    def in_flight(self) -> int:
        """Images in the slot or being processed."""
        with self._lock:
            return self._in_flight

    def submit(self, image_msg, detections_msg) -> None:
        """Hand a paired frame to the worker (replacing a waiting one, counted "frame_replaced")."""
        with self._lock:
            replaced = self._slot.put((image_msg, detections_msg))
            if not replaced:
                self._in_flight += 1
        if replaced:
            self._reporter.stats.dropped("frame_replaced")

    def close(self, timeout_s: float = 10.0) -> None:
        """Stop the thread, waiting up to ``timeout_s`` for the frame in progress."""
        self._stop.set()
        self._slot.close()
        self._thread.join(timeout=timeout_s)

    def _work(self) -> None:
        while not self._stop.is_set():
            item = self._slot.take(timeout=0.2)
            if item is None:
                continue
            try:
                self._process(*item)
            except Exception as error:  # the node must survive any single frame
                if not self._running():
                    return  # shutting down: the frame in progress could not be published, nothing failed
                self._reporter.error("frame_failed", f"frame failed: {type(error).__name__}: {error}")
            finally:
                with self._lock:
                    self._in_flight -= 1
