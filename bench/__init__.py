"""The benchmark suite of starmap_ros: ``python -m bench.run`` writes BENCHMARKS.md and a JSON file.

One module per area (machine, model latency, roofline, node overhead, decode cost, bag tools, generation and
training); ``bench.run`` measures them side by side in one process and ``bench.report`` renders the results.
The suite imports torch (reference latency, the training step); the runtime package never does.
"""
