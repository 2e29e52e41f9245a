#!/usr/bin/env bash
# Issue 13 ablation at equal wall-clock budget: one training run per lever against today's recipe, same data,
# same seed, same loader (memmap image cache), each evaluated on the test split; writes reports/ablation.md.
#
#   training/ablation.sh                      # data (once), every run below, the table
#   MINUTES=20 training/ablation.sh base fold # only these runs, 20 minutes each
#   training/ablation.sh table                # only rebuild reports/ablation.md from existing runs
#   PRESET=lite0_128 JOBS=2 THREADS=1 MINUTES=25 training/ablation.sh recipe   # round 2 (the rec_* runs)
#
# Every run trains with sparse targets unless its lever says --dense-targets (the data have depth images, so
# training.train's default, auto, would densify them all).
# Round 1 (base ... base_s1) adds one lever to the recipe the defaults had before issue 13. Round 2 (rec_*) starts
# from the recipe the shipped model was trained with (make campaign-train: AdamW + warm-up + cosine, symmetry
# folding, CanView weight 3, channels_last, curriculum shares 0.1/0.2/0.7) and changes one lever per run.
#
# Environment: PY (python, default .venv/bin/python), DATA (default data/synthetic/abl), MINUTES (training budget
# per run, default 5), THREADS (torch threads per run, default 2), VAL_SAMPLES (default 150), PRESET (model
# preset, default cpu_small), JOBS (runs trained side by side, default 1; with 2 on 2 cores use THREADS=1, so
# that both runs of a pair share the machine alike), TABLE (default reports/ablation.md, round 2:
# reports/ablation_recipe.md). Runs go to runs/abl_<name>,
# reports to reports/abl_<name>; the load average (uptime) before and after each run is kept in
# runs/abl_<name>/uptime.txt because the machine may be shared.
set -euo pipefail

PY=${PY:-.venv/bin/python}
DATA=${DATA:-data/synthetic/abl}
MINUTES=${MINUTES:-5}
THREADS=${THREADS:-2}
BATCH=16  # crops per step; the table's steps x BATCH / wall images/s uses it
VAL_SAMPLES=${VAL_SAMPLES:-150}
PRESET=${PRESET:-cpu_small}
JOBS=${JOBS:-1}
ALL_RUNS=(base fold dense nocurr cv3 adamw cl base_s1)
RECIPE_RUNS=(rec rec_s1 rec_nofold rec_dense rec_nocurr rec_cv1 rec_cv10 rec_rmsprop rec_dense_nocurr
             rec_dense_nocurr_s1)
TABLE=${TABLE:-reports/ablation.md}

recipe_flags() {  # the shipped model's recipe with one lever swapped: $1 optimiser, $2 fold, $3 CanView weight
    local opt="--optimizer adamw --lr 1e-3 --warmup-steps 100 --schedule cosine"
    [[ $1 == rmsprop ]] && opt="--optimizer rmsprop"
    echo "$opt ${2:+--fold-symmetry} --canview-weight $3 --channels-last --stage-fractions 0.1,0.2,0.7"
}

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
        rec) recipe_flags adamw fold 3 ;;
        rec_s1) echo "$(recipe_flags adamw fold 3) --seed 1" ;;
        rec_nofold) recipe_flags adamw "" 3 ;;
        rec_dense) echo "$(recipe_flags adamw fold 3) --dense-targets" ;;
        rec_nocurr) echo "$(recipe_flags adamw fold 3) --curriculum none" ;;
        rec_cv1) recipe_flags adamw fold 1 ;;
        rec_cv10) recipe_flags adamw fold 10 ;;
        rec_rmsprop) recipe_flags rmsprop fold 3 ;;
        rec_dense_nocurr) echo "$(recipe_flags adamw fold 3) --dense-targets --curriculum none" ;;
        rec_dense_nocurr_s1) echo "$(recipe_flags adamw fold 3) --dense-targets --curriculum none --seed 1" ;;
        *) echo "unknown run '$1' (known: ${ALL_RUNS[*]} cv10 combined ${RECIPE_RUNS[*]} table recipe)" >&2
           return 1 ;;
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
    "$PY" -m training.train --data "$DATA" --out "$out" --preset "$PRESET" --time-budget-minutes "$MINUTES" \
        ${seed:+--seed $seed} --threads "$THREADS" --workers 1 --batch-size "$BATCH" --val-samples "$VAL_SAMPLES" \
        --image-cache memmap --no-progress --dense-targets off $flags > "runs/abl_$name.log" 2>&1
    echo "end   $(uptime)" >> "$out/uptime.txt"
    # the closed-form depth fit (--depth-weight 1), the protocol of docs/ablation.md's tables: levers of training
    # are compared apart from the decoder's refinement (docs/solver.md)
    "$PY" -m training.evaluate --checkpoint "$out/last.pt" --data "$DATA" --split test --out "reports/abl_$name" \
        --threads "$THREADS" --depth-weight 1 --no-progress > "reports/abl_$name.log" 2>&1
}

write_table() {  # $TABLE: one row per finished run of the arguments
    BATCH=$BATCH TABLE=$TABLE "$PY" - "$@" <<'EOF'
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
open(os.environ["TABLE"], "w").write("\n".join(lines) + "\n")
print("\n".join(lines))
EOF
}

run_all() {  # JOBS runs at a time; a pair starts together so that both see the same load
    local name pids=()
    for name in "$@"; do
        train_and_evaluate "$name" &
        pids+=($!)
        if (( ${#pids[@]} >= JOBS )); then wait "${pids[@]}"; pids=(); fi
    done
    (( ${#pids[@]} == 0 )) || wait "${pids[@]}"
}

main() {
    local runs=("$@") table_runs=("${ALL_RUNS[@]}" cv10 combined)
    [[ ${#runs[@]} -eq 0 ]] && runs=("${ALL_RUNS[@]}")
    if [[ ${runs[*]} == recipe* ]]; then
        [[ ${runs[*]} == recipe ]] && runs=("${RECIPE_RUNS[@]}") || runs=("${runs[@]:1}")
        table_runs=("${RECIPE_RUNS[@]}")
        [[ $TABLE == reports/ablation.md ]] && TABLE=reports/ablation_recipe.md
    fi
    if [[ ${runs[*]} != "table" ]]; then
        for name in "${runs[@]}"; do lever_flags "$name" > /dev/null; done  # fail on a typo before any work
        make_data
        run_all "${runs[@]}"
    fi
    write_table "${table_runs[@]}"
}

main "$@"
