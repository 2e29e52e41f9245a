"""``starmap-bag``: run the pipeline over bags, evaluate, tune the decoder, play bags, inspect bags.

    starmap-bag run BAG --out OUT [--params config/starmap.yaml] [--image-topic T] [--detections-topic T|none]
    starmap-bag eval OUT --gt BAG [--gt-pose-topic T] [--gt-keypoints-topic T] [--report DIR]
    starmap-bag tune BAG --gt BAG --param peak_threshold=0.01:0.5:0.01 [--param ...] --metric acc_pi6 \
        --out DIR
    starmap-bag play BAG [--rate F] [--loop] [--remap /a:=/b]
    starmap-bag info BAG

BAG is a rosbag2 directory or a single .mcap / .db3 file. Errors are reported as one message saying what to
fix (exit status 2); Ctrl-C exits with 130 and leaves no complete-looking output.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from starmap_ros.bag.params import ParamsError
from starmap_ros.bag.report import ReportError
from starmap_ros.bag.storage import BagError
from starmap_ros.bag.writer import STORAGES, BagWriteError

EXPECTED_ERRORS = (BagError, ParamsError, BagWriteError, ReportError, ValueError, FileNotFoundError)


def _add_input_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--params", type=Path, default=None,
                        help="the node's parameter YAML (starmap_node: ros__parameters: ...); default: the "
                             "node's defaults for run, config/starmap.yaml for tune")
    parser.add_argument("--image-topic", default=None,
                        help="image topic (sensor_msgs/Image or CompressedImage); default: the bag's only "
                             "one")
    parser.add_argument("--detections-topic", default=None,
                        help="detections topic (vision_msgs/Detection2DArray or box-table PointCloud2), or "
                             "'none' for whole-image mode; default: the bag's only one")
    parser.add_argument("--camera-info-topic", default=None,
                        help="sensor_msgs/CameraInfo topic for pose positions (read when given or when "
                             "use_camera_info is true)")
    parser.add_argument("--live-sync", action="store_true",
                        help="pair images and detections as the live node does (its synchroniser, in log-time "
                             "order: a late detections message is dropped as stale) instead of by stamp across "
                             "the whole bag")
    parser.add_argument("--model", default=None, help="ONNX model; default: the parameter model_path")
    parser.add_argument("--threads", type=int, default=None, help="ONNX Runtime threads; default: parameter")
    parser.add_argument("--allow-truncated", action="store_true",
                        help="process a truncated bag up to the damage instead of failing")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_gt_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--gt", type=Path, required=True, help="bag with the ground-truth topics")
    parser.add_argument("--gt-pose-topic", default=None,
                        help="ground-truth geometry_msgs/PoseArray (optical frame, one pose per detection)")
    parser.add_argument("--gt-keypoints-topic", default=None,
                        help="ground-truth keypoint PointCloud2 (object_index, keypoint_id, u, v; score > 0 "
                             "= visible)")
    parser.add_argument("--gt-detections-topic", default=None,
                        help="detections topic of the ground-truth bag (class ids and boxes)")
    parser.add_argument("--no-plots", action="store_true",
                        help="write Markdown and JSON only (no matplotlib)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="starmap-bag", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the pipeline over a bag into an output folder")
    run.add_argument("bag", type=Path, help="input bag (directory or .mcap / .db3)")
    run.add_argument("--out", type=Path, required=True,
                     help="output folder (bag/, results.jsonl, summary.json)")
    run.add_argument("--storage", choices=STORAGES, default="mcap", help="storage of the output bag")
    _add_input_flags(run)
    ev = sub.add_parser("eval", help="metrics of a run's predictions against ground truth")
    ev.add_argument("out", type=Path, help="a `starmap-bag run` output folder")
    ev.add_argument("--report", type=Path, default=None, help="report folder; default OUT/eval")
    _add_gt_flags(ev)
    tune = sub.add_parser("tune", help="sweep decoder parameters, network run once")
    tune.add_argument("bag", type=Path, help="input bag")
    tune.add_argument("--param", action="append", required=True, metavar="NAME=START:STOP:STEP",
                      help="a parameter to sweep (peak_threshold, keypoint_id_max_distance, min_keypoints, "
                           "max_peaks, depth_weight, refine_max_deg), as START:STOP:STEP or V1,V2,...; "
                           "repeat for a grid")
    tune.add_argument("--metric", default="acc_pi6",
                      help="what to optimise: acc_pi6, acc_pi18, med_err_deg, pck_learned, pck_oracle, "
                           "failure_rate, keypoints_per_object")
    tune.add_argument("--out", type=Path, required=True,
                      help="folder for tune.md/json, plots, starmap_tuned.yaml")
    tune.add_argument("--cache", type=Path, default=None,
                      help="an .npz of network outputs: reused when it matches, written otherwise")
    _add_input_flags(tune)
    _add_gt_flags(tune)
    play = sub.add_parser("play", help="publish a bag over DDS at the recorded rate")
    play.add_argument("bag", type=Path, help="bag to play")
    play.add_argument("--rate", type=float, default=1.0, help="speed factor (2 = twice as fast)")
    play.add_argument("--loop", action="store_true", help="repeat until Ctrl-C")
    play.add_argument("--topic", action="append", default=None, help="play only this topic (repeatable)")
    play.add_argument("--remap", action="append", default=None, metavar="/recorded:=/published",
                      help="publish a topic under another name (repeatable)")
    play.add_argument("--wait-for", action="append", default=[], metavar="TOPIC",
                      help="wait until this (recorded) topic has a subscriber before playing (repeatable)")
    play.add_argument("--wait-timeout", type=float, default=10.0, help="seconds --wait-for waits at most")
    play.add_argument("--delay", type=float, default=0.5,
                      help="seconds to wait after --wait-for, before the first message, so that subscribers "
                           "finish matching the publishers (0 = none)")
    info = sub.add_parser("info", help="list a bag's files, topics and what the tools would use")
    info.add_argument("bag", type=Path, help="bag to inspect")
    return parser


def _run(args) -> int:
    from starmap_ros.bag.run import RunOptions, format_summary, run_bag

    options = RunOptions(args.image_topic, args.detections_topic, args.camera_info_topic, args.storage,
                         args.model, args.threads, overwrite=args.overwrite,
                         allow_truncated=args.allow_truncated, progress=not args.quiet,
                         live_sync=args.live_sync)
    summary = run_bag(args.bag, args.out, args.params, options)
    print(format_summary(summary, args.out))
    return 0


def _gt_topics(args) -> dict:
    return {"pose_topic": args.gt_pose_topic, "keypoints_topic": args.gt_keypoints_topic,
            "detections_topic": args.gt_detections_topic}


def _eval(args) -> int:
    from starmap_ros.bag import evaluate, report

    predictions, summary = evaluate.load_predictions(args.out)
    ground_truth, used = evaluate.load_ground_truth(args.gt, class_names=summary.get("class_names"),
                                                    **_gt_topics(args))
    result = evaluate.evaluate(predictions, ground_truth)
    result["ground_truth_topics"] = used
    folder = args.report or args.out / "eval"
    model = summary.get("model", {}).get("path")
    context = [f"predictions: {args.out} (bag {summary.get('bag')}, model {model})",
               f"ground truth: {args.gt} ({', '.join(f'{k} {v}' for k, v in used.items() if v)})"]
    files = report.write_eval_report(result, folder, context=context, plots=not args.no_plots)
    print(report.metrics_table(result))
    print(f"unmatched: {result['unmatched']}")
    print(f"wrote {', '.join(str(p) for p in files.values())}")
    return 0


def _tune(args) -> int:
    from starmap_ros.bag.run import RunOptions
    from starmap_ros.bag.tune import format_sweep, tune_bag

    options = RunOptions(args.image_topic, args.detections_topic, args.camera_info_topic, model=args.model,
                         threads=args.threads, overwrite=args.overwrite, allow_truncated=args.allow_truncated,
                         progress=not args.quiet, live_sync=args.live_sync)
    result = tune_bag(args.bag, args.gt, args.param, args.metric, args.out, args.params, options,
                      _gt_topics(args), args.cache, plots=not args.no_plots)
    print(format_sweep(result, args.out))
    return 0


def _play(args) -> int:
    from starmap_ros.bag.play import PlayOptions, parse_remap, play_bag

    options = PlayOptions(rate=args.rate, loop=args.loop, topics=tuple(args.topic) if args.topic else None,
                          remap=parse_remap(args.remap), wait_for=tuple(args.wait_for),
                          wait_timeout_s=args.wait_timeout, start_delay_s=args.delay)
    counts = play_bag(args.bag, options)
    print(f"published {sum(counts.values())} messages: {counts}")
    return 0


def _info(args) -> int:
    from starmap_ros.bag.reader import BagReader
    from starmap_ros.bag.topics import IMAGE_TYPES, detection_candidates

    with BagReader(args.bag) as reader:
        print(f"bag: {args.bag}")
        for path, storage in zip(reader.storage_files, reader.storage_ids):
            print(f"  file: {path} ({storage})")
        print(f"topics ({reader.message_count} messages):")
        print(reader.describe_topics())
        images = [n for n, t in reader.topics.items() if t.msgtype in IMAGE_TYPES]
        print(f"image topics: {images or 'none'}")
        print(f"detection topics: {detection_candidates(reader) or 'none'}")
        for msgtype, reason in reader.unknown_types.items():
            print(f"unknown type: {msgtype}: {reason}")
        for note in reader.notes:
            print(f"note: {note}")
    return 0


COMMANDS = {"run": _run, "eval": _eval, "tune": _tune, "play": _play, "info": _info}


def main(argv=None) -> int:
    """Entry point of ``starmap-bag`` / ``python -m starmap_ros.bag``; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except EXPECTED_ERRORS as error:
        print(f"starmap-bag {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"starmap-bag {args.command}: interrupted; no complete output was written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
