#!/usr/bin/env bash
# Issue 13 ablation at equal wall-clock budget: one training run per lever against today's recipe, same data,
# same seed, same loader (memmap image cache), each evaluated on the test split; writes reports/ablation.md.
#
#   training/ablation.sh                      # data (once), every run below, the table
#   MINUTES=20 training/ablation.sh base fold # only these runs, 20 minutes each
#   training/ablation.sh table                # only rebuild reports/ablation.md from existing runs
#
# Environment: PY (python, default .venv/bin/python), DATA (default data/synthetic/abl), MINUTES (training budget
# per run, default 5), THREADS (torch threads, default 2), VAL_SAMPLES (default 150). Runs go to runs/abl_<name>,
# reports to reports/abl_<name>; the load average (uptime) before and after each run is kept in
# runs/abl_<name>/uptime.txt because the machine may be shared.
set -euo pipefail

PY=${PY:-.venv/bin/python}
DATA=${DATA:-data/synthetic/abl}
MINUTES=${MINUTES:-5}
THREADS=${THREADS:-2}
BATCH=16  # crops per step; the table's steps x BATCH / wall images/s uses it
VAL_SAMPLES=${VAL_SAMPLES:-150}
ALL_RUNS=(base fold dense nocurr cv3 adamw cl base_s1)

lever_flags() {  # the flags that make run $1 differ from today's recipe
    case "$1" in
        base) echo "" ;;
        base_s1) echo "--seed 1" ;;
        fold) echo "--fold-symmetry" ;;
        dense) echo "--dense-targets" ;;
        nocurr) echo "--curriculum none" ;;
        cv3) echo "--canview-weight 3" ;;
        cv10) echo "--canview-weight 10" ;;
        adamw) echo "--optimizer adamw --lr 1e-3 --warmup-steps 100 --schedule cosine" ;;
        cl) echo "--channels-last" ;;
        combined) echo "${COMBINED_FLAGS:?set COMBINED_FLAGS to the flags of the winning levers}" ;;
        *) echo "unknown run '$1' (known: ${ALL_RUNS[*]} cv10 combined table)" >&2; return 1 ;;
    esac
}

make_data() {  # generation reuses an existing cache made with the same arguments
    "$PY" -m training.synthetic.generate --out "$DATA" --train 4000 --val 300 --test 500 --novel 0 --size 256 \
        --seed 0 --workers 2 --dense --quiet
    "$PY" -m training.cache_memmap --data "$DATA" --splits train val
}

train_and_evaluate() {
    local name=$1 out=runs/abl_$1 flags seed=0
    flags=$(lever_flags "$name")
    [[ $flags == *"--seed "* ]] && seed=""  # the lever sets its own seed
    mkdir -p "$out"
    echo "start $(uptime)" > "$out/uptime.txt"
    # shellcheck disable=SC2086  # flags are word lists on purpose
    "$PY" -m training.train --data "$DATA" --out "$out" --preset cpu_small --time-budget-minutes "$MINUTES" \
        ${seed:+--seed $seed} --threads "$THREADS" --workers 1 --batch-size "$BATCH" --val-samples "$VAL_SAMPLES" \
        --image-cache memmap --no-progress $flags > "runs/abl_$name.log" 2>&1
    echo "end   $(uptime)" >> "$out/uptime.txt"
    "$PY" -m training.evaluate --checkpoint "$out/last.pt" --data "$DATA" --split test --out "reports/abl_$name" \
        --threads "$THREADS" --no-progress > "reports/abl_$name.log" 2>&1
}

write_table() {  # reports/ablation.md: one row per finished run
    BATCH=$BATCH "$PY" - "${ALL_RUNS[@]}" cv10 combined <<'EOF'
import csv, json, os, re, sys

def row(name):
    report, log = f"reports/abl_{name}/report.json", f"runs/abl_{name}/train_log.csv"
    if not all(map(os.path.isfile, (report, log, f"runs/abl_{name}/summary.json"))):
        return None
    split = json.load(open(report))["splits"]["test"]
    plain = split["rotation"]["predicted/depth"]["overall"]
    sym = split["rotation_sym"]["predicted/depth"]["overall"]
    rows = list(csv.DictReader(open(log)))
    rate = sorted(float(r["images_per_s"]) for r in rows)[len(rows) // 2]
    summary = json.load(open(f"runs/abl_{name}/summary.json"))
    steps, wall, batch = summary["metrics"]["step"], summary["wall_time_s"], int(os.environ["BATCH"])
    loads = re.findall(r"load average: ([\d.]+)", open(f"runs/abl_{name}/uptime.txt").read())
    cells = [plain["acc_pi6"], plain["acc_pi18"], plain["med_err_deg"], sym["acc_pi6"], sym["acc_pi18"],
             sym["med_err_deg"]]
    return (f"| {name} | " + " | ".join(f"{c:.1f}" if i in (2, 5) else f"{c:.3f}" for i, c in enumerate(cells))
            + f" | {steps} | {float(rows[0]['elapsed_s']):.0f} | {rate:.1f} | {batch * steps / wall:.1f}"
            + f" | {' -> '.join(loads)} |")

lines = ["| run | Acc@pi/6 | Acc@pi/18 | MedErr deg | sym Acc@pi/6 | sym Acc@pi/18 | sym MedErr deg | steps | "
         "s to first log row | images/s (median log row) | images/s (steps x batch / wall) | load 1 min start -> end |",
         "|---" * 12 + "|"]
lines += [r for r in map(row, sys.argv[1:]) if r]
open("reports/ablation.md", "w").write("\n".join(lines) + "\n")
print("\n".join(lines))
EOF
}

main() {
    local runs=("$@")
    [[ ${#runs[@]} -eq 0 ]] && runs=("${ALL_RUNS[@]}")
    if [[ ${runs[*]} != "table" ]]; then
        for name in "${runs[@]}"; do lever_flags "$name" > /dev/null; done  # fail on a typo before any work
        make_data
        for name in "${runs[@]}"; do train_and_evaluate "$name"; done
    fi
    write_table
}

main "$@"
