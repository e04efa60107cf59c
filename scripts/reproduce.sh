#!/usr/bin/env bash
# The long runs behind docs/reproduction.md: sac, oac, oac2 on Hopper-v5, HalfCheetah-v5, Ant-v5,
# seeds 0-2, 100 000 environment steps each, and Stable-Baselines3's SAC on Hopper-v5 beside them.
# STEPS=1000000 (the paper's budget) gives the same cells another budget, with their own run
# folders ($HOME/oac2-runs/reproduction-1m) and their own committed folder (docs/reproduction-1m/);
# SMOOTH=<N> sets the report's curve smoothing (`oac2 plot --smooth`; 20 evaluations at 1M);
# CELLS=<regex> keeps only the cells whose name matches, e.g.
#   STEPS=1000000 CELLS='^Hopper-v5_(sac|oac2)_' scripts/reproduce.sh run
#
#   scripts/reproduce.sh run [RUNS]      run (or continue) every cell, JOBS at a time (default 2)
#   scripts/reproduce.sh status [RUNS]   one line per cell: done / partial (steps, and the pace of
#                                        its last 20 epochs with the time left) / not started
#   scripts/reproduce.sh collect [RUNS]  copy the finished runs' small outputs into
#                                        docs/reproduction/ (PARTIAL=1: the unfinished ones'
#                                        too, so far as they have got)
#   scripts/reproduce.sh report          regenerate the plots and the tables of
#                                        docs/reproduction.md (docs/reproduction-1m.md, ...)
#                                        from the committed CSVs alone
#   scripts/reproduce.sh pause [RUNS]    stop the running cells' processes (SIGSTOP) for a quiet
#                                        benchmark window; `unpause` continues them (SIGCONT)
#                                        and appends each pause to the run's pauses.csv, which
#                                        the report takes out of the run's wall clock. A pause
#                                        changes no number of a run, only its clock.
#                                        PAUSE_ONLY=ours pauses ours and leaves SB3's running;
#                                        PAUSE_CELLS=<regex> only the cells whose name matches.
#
# RUNS defaults to $HOME/oac2-runs/reproduction: run folders live outside the checkout (it may be
# laid anew), and every run of ours resumes exactly from its newest checkpoint, so `run` can be
# stopped (Ctrl-C, SIGTERM, a lost machine) and called again: finished cells are skipped,
# interrupted ones resume, nothing is redone. An SB3 run cannot resume; an unfinished one starts
# over. Each run is one thread (RAYON_NUM_THREADS=1, torch/XLA one thread), at niceness NICE
# (default 19): builds, tests and benchmarks on the same machine come first, and the runs take
# what is left (the niceness changes no number, only the clock).
#
# The oac2 binary and libmujoco are copied once into RUNS/bin/<commit>/ and every later call uses
# that copy, so a run that spans sessions is finished by the code that started it (the commit is
# recorded in RUNS/bin/current).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
cmd=${1:-status}
JOBS=${JOBS:-2}
STEPS=${STEPS:-100000}
[[ $STEPS =~ ^[1-9][0-9]*$ ]] || { echo "STEPS=$STEPS: expected a positive whole number of environment steps" >&2; exit 2; }
# The budget's name in folder names: none for the first budget (100k), -1m, -300k, ... otherwise.
# LABEL is the budget in titles: 100k, 1M, 300k, ...
if ((STEPS % 1000000 == 0)); then
    LABEL=$((STEPS / 1000000))M BUDGET=-$((STEPS / 1000000))m
elif ((STEPS % 1000 == 0)); then
    LABEL=$((STEPS / 1000))k BUDGET=-$((STEPS / 1000))k
else
    LABEL=$STEPS BUDGET=-$STEPS
fi
((STEPS == 100000)) && BUDGET=""
RUNS=${2:-$HOME/oac2-runs/reproduction$BUDGET}
# Where the budget's runs are committed (DOCS=<folder> elsewhere: the script's tests).
DOCS=${DOCS:-$ROOT/docs/reproduction$BUDGET}
SEEDS=${SEEDS:-"0 1 2"}
CELLS=${CELLS:-}
# The report's curves: each run's trailing mean over SMOOTH evaluations (oac2 plot --smooth);
# none at 100k (the committed plots), 2 % of the budget above 200k (20 evaluations at 1M).
SMOOTH=${SMOOTH:-$((STEPS >= 200000 ? STEPS / 50000 : 1))}
# Checkpoint every 5 epochs (5 000 steps) instead of 10: a killed run loses less. Checkpointing
# never changes a number of the run.
CKPT_EVERY=${CKPT_EVERY:-5}
NICE=${NICE:-19}
[[ $NICE =~ ^-?(0|[1-9][0-9]?)$ ]] && ((NICE >= -20 && NICE <= 19)) ||
    { echo "NICE=$NICE: expected a niceness from -20 to 19" >&2; exit 2; }

# The cells in the order they are started: the SB3 comparison on Hopper first (done, committed),
# then one seed of every other cell before the next seed, so that a session cut short still
# leaves a whole seed of each task and algorithm.
all_cells() {
    for s in $SEEDS; do
        echo "sb3 Hopper-v5 sb3-sac $s"
        echo "oac2 Hopper-v5 sac $s"
        echo "oac2 Hopper-v5 oac2 $s"
    done
    for s in $SEEDS; do
        for env in HalfCheetah-v5 Ant-v5; do
            for algo in oac2 sac; do echo "oac2 $env $algo $s"; done
        done
        for env in HalfCheetah-v5 Ant-v5 Hopper-v5; do echo "oac2 $env oac $s"; done
    done
}

# The cells of this call: all of them, or those whose name {env}_{algo}_s{seed} matches CELLS.
cells() {
    all_cells | while read -r kind env algo seed; do
        if [[ -n $CELLS && ! ${env}_${algo}_s${seed} =~ $CELLS ]]; then continue; fi
        echo "$kind $env $algo $seed"
    done
}

freeze_binary() {
    mkdir -p "$RUNS/bin"
    if [[ -f $RUNS/bin/current ]]; then
        BIN=$RUNS/bin/$(cat "$RUNS/bin/current")
        [[ -x $BIN/oac2 ]] && return
    fi
    cargo xtask provision >&2
    cargo build --release --bin oac2 >&2
    local commit
    commit=$(git rev-parse --short=12 HEAD)$(git diff --quiet HEAD -- src Cargo.toml Cargo.lock || echo "-dirty")
    BIN=$RUNS/bin/$commit
    mkdir -p "$BIN"
    cp target/release/oac2 "$BIN/oac2"
    cp .mujoco/mujoco-3.17.0/lib/libmujoco.so.3.17.0 "$BIN/"
    echo "$commit" >"$RUNS/bin/current"
    echo "froze oac2 $commit into $BIN" >&2
}

# The steps a run folder has reached (from metrics.csv, or an SB3 run's metrics.csv.part), or 0.
steps_of() {
    local f=$1/metrics.csv
    [[ -f $f ]] || f=$1/metrics.csv.part
    [[ -f $f ]] || { echo 0; return; }
    awk -F, 'NR == 1 { for (i = 1; i <= NF; i++) if ($i == "env_steps") c = i; next }
             c { s = $c } END { print (s ~ /^[0-9]+$/) ? s : 0 }' "$f"
}

# A run's recent pace from its timing.csv, for `status`: "; 201 steps/s over its last 20 epochs,
# about 68 min left" (the epochs' own wall clock, so a stop between two runs of `run` does not
# count; the first epoch, the warm-up's fast random steps, never does), or nothing.
pace_of() {
    local f=$1/timing.csv
    [[ -f $f ]] || return 0
    awk -F, -v total="$STEPS" '
        NR == 1 { for (i = 1; i <= NF; i++) { if ($i == "env_steps") cs = i; if ($i == "wall_s") cw = i }; next }
        cs && cw && $cs ~ /^[0-9]+$/ && $cw ~ /^[0-9.]+$/ { n++; s[n] = $cs; w[n] = $cw }
        END {
            k = (n - 1 < 20) ? n - 1 : 20
            if (k < 1) exit
            secs = 0; for (i = n - k + 1; i <= n; i++) secs += w[i]
            if (secs <= 0) exit
            rate = (s[n] - s[n - k]) / secs
            if (rate <= 0) exit
            left = (total - s[n]) / rate
            when = (left < 5400) ? sprintf("%.0f min", left / 60) : sprintf("%.1f h", left / 3600)
            printf "; %.0f steps/s over its last %d epochs, about %s left", rate, k, when
        }' "$f"
}

# Runs one cell: `kind env algo seed` (called by xargs).
run_cell() {
    local kind=$1 env=$2 algo=$3 seed=$4
    local dir=$RUNS/${env}_${algo}_s${seed}
    local log=$RUNS/logs/${env}_${algo}_s${seed}.log
    mkdir -p "$RUNS/logs"
    export RAYON_NUM_THREADS=1
    # This cell's shell and all it starts (a niceness is inherited).
    renice -n "$NICE" -p $$ >/dev/null
    # Collected already (docs/reproduction/ of the checkout): done, even on a new machine whose
    # RUNS is empty.
    local kept=$DOCS/${env}_${algo}_s${seed}
    if [[ -f $kept/summary.json ]] || { [[ $kind == sb3 ]] && [[ -f $kept/metrics.csv ]]; }; then
        return 0
    fi
    if [[ $kind == sb3 ]]; then
        local csv=$dir/metrics.csv
        if [[ -f $csv ]] && [[ $(steps_of "$dir") -ge $STEPS ]]; then return 0; fi
        mkdir -p "$dir"
        rm -f "$dir/pauses.csv" # it starts over: an earlier attempt's pauses are not this run's
        printf '{"env": "%s", "algo": "sb3-sac", "seed": %s}\n' "$env" "$seed" >"$dir/run.json"
        local py
        # Another caller's first set-up may still be installing into the same venv: wait for it.
        while pgrep -f "peers/setup.sh" >/dev/null; do sleep 20; done
        py=$(bash "$ROOT/../shared/peers/setup.sh" 2>>"$log")
        echo "$(date -u +%FT%TZ) start sb3 $env s$seed" >>"$log"
        "$py" "$ROOT/../shared/peers/sac_train.py" sb3 "$env" "$seed" "$STEPS" "$csv.part" \
            --threads 1 >>"$log" 2>&1 && mv "$csv.part" "$csv"
        echo "$(date -u +%FT%TZ) end sb3 $env s$seed rc=$?" >>"$log"
        return 0
    fi
    if [[ -f $dir/summary.json ]]; then return 0; fi
    echo "$(date -u +%FT%TZ) start $env $algo s$seed" >>"$log"
    if compgen -G "$dir/checkpoint/step-*.ckpt" >/dev/null; then
        LD_LIBRARY_PATH=$BIN "$BIN/oac2" resume "$dir" >>"$log" 2>&1 || true
    else
        LD_LIBRARY_PATH=$BIN "$BIN/oac2" train --env "$env" --algo "$algo" --seed "$seed" \
            --total-steps "$STEPS" --warmup 10000 --checkpoint-every "$CKPT_EVERY" \
            --out "$dir" --force >>"$log" 2>&1 || true
    fi
    echo "$(date -u +%FT%TZ) end $env $algo s$seed" >>"$log"
}

# The dispatch below and the `exit` after it are one command, which bash reads whole before it
# runs it: a checkout edited while a long `run` is going cannot feed the running script lines
# from the new file (bash reads a script as it goes).
case $cmd in
run)
    freeze_binary
    export -f run_cell steps_of
    export RUNS BIN STEPS CKPT_EVERY ROOT DOCS NICE
    cells | xargs -P "$JOBS" -L 1 bash -c 'run_cell "$@"' _
    ;;
status)
    cells | while read -r kind env algo seed; do
        dir=$RUNS/${env}_${algo}_s${seed}
        kept=$DOCS/${env}_${algo}_s${seed}
        if [[ -f $dir/summary.json ]] || { [[ $kind == sb3 ]] && [[ -f $dir/metrics.csv ]]; }; then
            state=done
        elif [[ -f $kept/summary.json ]] || { [[ $kind == sb3 ]] && [[ -f $kept/metrics.csv ]]; }; then
            state="done (collected in ${kept#"$ROOT"/})"
        elif [[ -d $dir ]]; then
            state="partial ($(steps_of "$dir") steps$(pace_of "$dir"))"
        else
            state="not started"
        fi
        printf '%-28s %s\n' "${env}_${algo}_s${seed}" "$state"
    done
    ;;
collect)
    # Only finished runs unless PARTIAL=1: a run in progress cuts every curve of its group to
    # its length (the report marks it unfinished; a later collect overwrites it).
    out=$DOCS
    mkdir -p "$out"
    cells | while read -r kind env algo seed; do
        name=${env}_${algo}_s${seed}
        dir=$RUNS/$name
        if [[ $kind == sb3 ]]; then
            [[ -f $dir/metrics.csv ]] || continue
        elif [[ ${PARTIAL:-} == 1 ]]; then
            [[ -f $dir/metrics.csv ]] && [[ $(steps_of "$dir") -gt 0 ]] || continue
        else
            [[ -f $dir/summary.json ]] || continue
        fi
        mkdir -p "$out/$name"
        for f in metrics.csv config.toml summary.json timing.csv run.json pauses.csv; do
            if [[ -f $dir/$f ]]; then
                cp "$dir/$f" "$out/$name/$f"
                # A run still going may be mid-line: keep the copy's whole lines only.
                if [[ -s $out/$name/$f && $(tail -c 1 "$out/$name/$f" | od -An -tx1 | tr -d ' ') != 0a ]]; then
                    sed -i '$d' "$out/$name/$f"
                fi
            fi
        done
    done
    echo "copied the $([[ ${PARTIAL:-} == 1 ]] && echo "finished and unfinished" || echo finished) runs into $out" >&2
    ;;
report)
    out=$DOCS
    oac2() { cargo xtask run -- "$@"; }
    shopt -s nullglob
    ours=("$out"/*_sac_s* "$out"/*_oac_s* "$out"/*_oac2_s*)
    [[ ${#ours[@]} -gt 0 ]] || { echo "no runs in $out yet" >&2; exit 1; }
    [[ -f $DOCS.md ]] || { echo "$DOCS.md is missing: the tables are written into it" >&2; exit 1; }
    # The title names the algorithms and tasks the runs hold (at 1M: SAC and OAC2 on Hopper-v5).
    # `ours` is in the paper's order (SAC, OAC, OAC2), each name TASK_ALGO_sSEED.
    names=() tasks=()
    for d in "${ours[@]}"; do
        run=$(basename "$d") task=${run%_*_s*} algo=${run%_s*}
        algo=${algo##*_} algo=${algo^^}
        [[ " ${names[*]} " == *" $algo "* ]] || names+=("$algo")
        [[ " ${tasks[*]} " == *" $task "* ]] || tasks+=("$task")
    done
    what=$(printf '%s, ' "${names[@]}"); what=${what%, }
    where="MuJoCo v5"; ((${#tasks[@]} == 1)) && where=${tasks[0]}
    oac2 plot "${ours[@]}" -o "$out/curves.png" --width 1800 --height 600 --smooth "$SMOOTH" \
        --title "$what on $where, $LABEL steps: mean ± std over seeds"
    oac2 plot "${ours[@]}" -o "$out/curves-iqm.png" --width 1800 --height 600 --aggregate iqm \
        --smooth "$SMOOTH" --title "IQM over seeds with 95 % stratified-bootstrap CI"
    sb3=("$out"/Hopper-v5_sb3-sac_s*)
    if [[ ${#sb3[@]} -gt 0 ]]; then
        sac=("$out"/Hopper-v5_sac_s* "${sb3[@]}")
        oac2 plot "${sac[@]}" -o "$out/hopper-sac-vs-sb3.png" --width 1000 --height 700 \
            --title "Hopper-v5: oac2's SAC against Stable-Baselines3's SAC"
    fi
    oac2 report "$out"/*/ --total-steps "$STEPS" --update "$DOCS.md"
    ;;
pause)
    paused=$RUNS/paused
    # The trainer processes of running cells: an oac2 of RUNS/bin or the SB3 peer script, each
    # naming its run folder RUNS/<cell> on its command line.
    # PAUSE_ONLY=ours leaves the SB3 runs going (they cannot resume, so one may be let finish).
    ps -eo pid=,args= | awk -v runs="$RUNS/" -v only="${PAUSE_ONLY:-}" '
        index($0, runs) && ($0 ~ /\/bin\/[^ ]*\/oac2 (train|resume) / || (only != "ours" && $0 ~ /sac_train\.py /)) {
            for (i = 2; i <= NF; i++) if (index($i, runs) == 1 && index($i, runs "bin/") != 1) {
                d = substr($i, length(runs) + 1); sub(/\/.*/, "", d); print $1, runs d; break
            }
        }' | while read -r pid dir; do
        # PAUSE_CELLS=<regex> pauses only the cells whose name matches (e.g. one of the two, to
        # free one core for a one-thread benchmark).
        if [[ -n ${PAUSE_CELLS:-} && ! $(basename "$dir") =~ $PAUSE_CELLS ]]; then continue; fi
        # Already paused by an earlier call: keep its first record.
        if [[ -f $paused ]] && grep -q "^$pid " "$paused"; then continue; fi
        echo "$pid $dir $(steps_of "$dir") $(date +%s.%N)" >>"$paused"
        kill -STOP "$pid"
        echo "paused $pid ($(basename "$dir"), at $(steps_of "$dir") steps)" >&2
    done
    [[ -f $paused ]] || echo "no running cell found" >&2
    ;;
unpause)
    paused=$RUNS/paused
    [[ -f $paused ]] || { echo "nothing is paused ($paused does not exist)" >&2; exit 1; }
    now=$(date +%s.%N)
    while read -r pid dir after start; do
        kill -CONT "$pid" 2>/dev/null || echo "process $pid has gone" >&2
        [[ -f $dir/pauses.csv ]] || echo "after_env_steps,seconds" >"$dir/pauses.csv"
        secs=$(awk -v a="$start" -v b="$now" 'BEGIN { printf "%.1f", b - a }')
        echo "$after,$secs" >>"$dir/pauses.csv"
        echo "continued $pid ($(basename "$dir")) after ${secs} s" >&2
    done <"$paused"
    rm "$paused"
    ;;
*)
    echo "usage: $0 run|status|collect|report|pause|unpause [RUNS]" >&2
    exit 2
    ;;
esac; exit
