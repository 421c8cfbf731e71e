#!/usr/bin/env bash
# The nightly lattice benchmark (paper Table 1): runs `physsplat bench lattice` on every dataset it
# finds, keeps a dated history of results.json and table.md, compares with the previous night and
# exits 5 on a regression (any other non-zero code: the run itself failed).
#
#   ci/nightly.sh [DATA_DIR] [-- extra bench lattice flags]
#
# DATA_DIR defaults to ../shared/data/lattice; a dataset is a folder there with
# transforms_train.json and lattice_<op>.json files. NIGHTLY_DIR (default ./nightly) holds
#   work/                the report folder of the latest run, with work/scenes/ (trained scenes,
#                        reused while the training inputs and the build are unchanged) and
#                        work/cells/ (each operator's scores, reused while its scene, split,
#                        lattice and build are unchanged)
#   history/YYYY-MM-DD/  results.json and table.md of each night
# A night killed halfway keeps every scene it finished training and every operator it finished
# scoring: run the script again and it continues with the rest.
#
# From cron (03:00 every night, from a checkout):
#   0 3 * * * cd /path/to/physsplat && ci/nightly.sh >> nightly/cron.log 2>&1
# As a Slurm job (as `physsplat export slurm` writes them: one task, the CPUs it may use):
#   sbatch --job-name=physsplat-nightly --cpus-per-task=16 --time=2:00:00 \
#          --output=nightly/slurm-%j.log --wrap "cd $PWD && ci/nightly.sh"
set -euo pipefail
cd "$(dirname "$0")/.."
data_dir="${1:-../shared/data/lattice}"
[ "$#" -gt 0 ] && shift
[ "${1:-}" = "--" ] && shift
nightly="${NIGHTLY_DIR:-nightly}"

datasets=()
for d in "$data_dir"/*/; do
    d="${d%/}"
    if [ -f "$d/transforms_train.json" ] && compgen -G "$d/lattice_*.json" > /dev/null; then
        datasets+=("$d")
    fi
done
if [ "${#datasets[@]}" -eq 0 ]; then
    echo "nightly: no lattice datasets in $data_dir" >&2
    exit 3
fi

cargo build --release --locked
# The build id that decides whether a trained scene is reused: the commit, marked when the tree
# has changes of its own.
if commit="$(git rev-parse HEAD 2> /dev/null)"; then
    git diff --quiet HEAD -- 2> /dev/null || commit="$commit-dirty-$(git diff HEAD | sha256sum | cut -c1-12)"
    export PHYSSPLAT_BUILD_ID="$commit"
fi

today="$(date +%F)"
mkdir -p "$nightly/history"
# The newest earlier night is the baseline.
previous=""
for h in $(ls -1 "$nightly/history" 2> /dev/null | sort -r); do
    if [ "$h" != "$today" ] && [ -f "$nightly/history/$h/results.json" ]; then
        previous="$nightly/history/$h/results.json"
        break
    fi
done
baseline=()
[ -n "$previous" ] && baseline=(--baseline "$previous")

status=0
target/release/physsplat --progress plain bench lattice "${datasets[@]}" --out "$nightly/work" \
    "${baseline[@]}" "$@" || status=$?
# A regression (5) still ran to the end and wrote its report: keep it in the history.
if [ "$status" -eq 0 ] || [ "$status" -eq 5 ]; then
    mkdir -p "$nightly/history/$today"
    cp "$nightly/work/results.json" "$nightly/work/table.md" "$nightly/history/$today/"
    echo "nightly: $nightly/history/$today/table.md${previous:+ (compared with $previous)}"
fi
exit "$status"
