#!/usr/bin/env bash
# The experiment matrix behind docs/results.md. Each line is one `concerto train` run into runs/<name>;
# finished runs (with summary.json) are skipped, so the script can be resumed. Then `concerto report`
# turns runs/ into docs/results.md and docs/img/*.png.
#
#   scripts/results.sh [GROUP...]     GROUP: paper pure table4 core ablation seeds actor actor100 guarded
#                                     (default: all but guarded, in that order)
#   CONCERTO=path/to/concerto JOBS=2 STEPS=450000 RUNS=runs REPORT=1 scripts/results.sh core
set -euo pipefail
cd "$(dirname "$0")/.."
BIN="${CONCERTO:-target/release/concerto}"
JOBS="${JOBS:-2}"
STEPS="${STEPS:-450000}"
RUNS="${RUNS:-runs}"
# Runs shorter than the paper's 450k steps get the step count in their name.
SUF=""; [ "$STEPS" = 450000 ] || SUF="-$STEPS"
CONDS="${CONDS:-20hz-standard 40hz-standard 40hz-maneuvering 60hz-standard}"
groups=("$@")
[ "${#groups[@]}" -eq 0 ] && groups=(paper pure table4 core ablation seeds actor actor100)
# Table 4 does not fix a run length; its runs are shorter.
T4STEPS="${T4STEPS:-100000}"
T4SUF=""; [ "$T4STEPS" = 450000 ] || T4SUF="-$T4STEPS"

jobs_for() {
    case "$1" in
        core) for c in $CONDS; do echo "default-pid-$c-s0 --condition $c --seed 0 --steps $STEPS"; done ;;
        pure) for c in $CONDS; do echo "default-none-$c-s0 --condition $c --controller none --seed 0 --steps 20000"; done ;;
        paper)
            for c in $CONDS; do
                echo "paper-pid-$c-s0$SUF --condition $c --seed 0 --steps $STEPS --preset paper"
                echo "paper-pid-nocomposer-$c-s0$SUF --condition $c --seed 0 --steps $STEPS --preset paper --no-composer"
                echo "paper-pid-guarded-$c-s0$SUF --condition $c --seed 0 --steps $STEPS --preset paper --composer-mode guarded"
            done ;;
        ablation)
            for c in $CONDS; do
                [ -n "$SUF" ] && echo "default-pid-$c-s0$SUF --condition $c --seed 0 --steps $STEPS"
                echo "default-pid-nocomposer-$c-s0$SUF --condition $c --seed 0 --steps $STEPS --no-composer"
            done ;;
        guarded) for c in $CONDS; do echo "default-pid-guarded-$c-s0$SUF --condition $c --seed 0 --steps $STEPS --composer-mode guarded"; done ;;
        actor) for c in $CONDS; do echo "default-pid-mlp-$c-s0$SUF --condition $c --seed 0 --steps $STEPS --actor mlp"; done ;;
        actor100)
            for c in $CONDS; do
                echo "default-pid-$c-s0-100000 --condition $c --seed 0 --steps 100000"
                echo "default-pid-mlp-$c-s0-100000 --condition $c --seed 0 --steps 100000 --actor mlp"
            done ;;
        seeds) for s in 1 2; do for c in $CONDS; do echo "default-pid-$c-s$s --condition $c --seed $s --steps $STEPS"; done; done ;;
        table4) for k in pi pd; do for c in $CONDS; do echo "default-$k-$c-s0$T4SUF --condition $c --controller $k --seed 0 --steps $T4STEPS"; done; done ;;
        *) echo "unknown group $1" >&2; exit 2 ;;
    esac
}

mkdir -p "$RUNS"
for g in "${groups[@]}"; do jobs_for "$g"; done | while read -r name args; do
    [ -f "$RUNS/$name/summary.json" ] && continue
    echo "$name $args"
done | xargs -P "$JOBS" -L 1 bash -c 'name=$0; "'"$BIN"'" train "$@" --out "'"$RUNS"'/$name" > "'"$RUNS"'/$name.log" 2>&1 && echo "done $name" || echo "FAILED $name"'

[ "${REPORT:-1}" = 1 ] || exit 0
mkdir -p docs/img
"$BIN" report --runs "$RUNS" --out docs/results.md --plots docs/img
echo "wrote docs/results.md"
