#!/usr/bin/env bash
# The nightly lattice benchmark (paper Table 1): runs `physsplat bench lattice` on every dataset it
# finds, keeps a dated history of results.json and table.md, compares with the previous night and
# exits 5 on a regression (any other non-zero code: the run itself failed; 1 is worth retrying).
#
#   ci/nightly.sh [DATA_DIR] [-- bench lattice flags, instead of the nightly's own]
#
# DATA_DIR defaults to ../shared/data/lattice (relative to the checkout); a dataset is a folder
# there with transforms_train.json and lattice_<op>.json files. NIGHTLY_DIR (default nightly, in
# the checkout) holds
#   work/                the report folder of the latest run, with work/scenes/ (trained scenes,
#                        reused while the training inputs and the build are unchanged) and
#                        work/cells/ (each operator's scores, reused while its scene, split,
#                        lattice and build are unchanged)
#   history/YYYY-MM-DD/  results.json and table.md of each night that ran to the end
#   lock                 held while a night runs: a second night started meanwhile exits 1 at once
# The script builds target/release/physsplat first (cargo must be on PATH); PHYSSPLAT=EXECUTABLE
# uses that physsplat instead and builds nothing.
#
# Resuming: a night killed halfway (a crash, a reboot, Slurm's time limit or a requeue) keeps every
# scene it finished training and every operator it finished scoring, and writes no history. Run the
# script again and it trains and scores only the rest; once it ends, that night's history is
# written under the date it ended.
#
# From cron (03:00 every night; cron's PATH has no ~/.cargo/bin and the log's folder must exist):
#   0 3 * * * cd /path/to/physsplat && mkdir -p nightly && PATH="$HOME/.cargo/bin:$PATH" ci/nightly.sh >> nightly/cron.log 2>&1
#
# As a Slurm job: the #SBATCH lines below follow `physsplat export slurm` (job name physsplat-…,
# one log per job that a requeued run appends to, requeueable). From the checkout's root:
#   mkdir -p nightly/logs && sbatch ci/nightly.sh [DATA_DIR]
# Options on sbatch's command line override the lines below (--cpus-per-task, --time,
# --partition). Every night from cron through Slurm:
#   0 3 * * * cd /path/to/physsplat && mkdir -p nightly/logs && sbatch ci/nightly.sh
# A job that hits its time limit is resumed by submitting it again (or by `scontrol requeue ID`).
#SBATCH --job-name=physsplat-nightly
#SBATCH --output=nightly/logs/slurm-%j.log
#SBATCH --open-mode=append
#SBATCH --requeue
#SBATCH --cpus-per-task=16
#SBATCH --time=2:00:00
set -euo pipefail
# sbatch runs a copy of this script from its spool folder: the checkout is then the folder the
# job was submitted from.
root="$(cd "$(dirname "$0")/.." && pwd)"
if [ ! -f "$root/ci/nightly.sh" ] && [ -n "${SLURM_SUBMIT_DIR:-}" ]; then
    root="$SLURM_SUBMIT_DIR"
fi
if [ ! -f "$root/ci/nightly.sh" ] || [ ! -f "$root/Cargo.toml" ]; then
    echo "nightly: $root is not a physsplat checkout; run ci/nightly.sh from one (sbatch: submit from its root)" >&2
    exit 2
fi
cd "$root"
data_dir="${1:-../shared/data/lattice}"
[ "$#" -gt 0 ] && shift
# The nightly's settings, the ones that meet the benchmark's targets (README): the renderer's
# filter matched to the images' (Cycles' 1.5-pixel Blackman-Harris window, 0.043 px²), and the
# emission-only objects, which have no view dependence to learn, trained at SH degree 0 for
# 12 000 iterations (lit ones at degree 3 for 3000). Flags after `--` replace all of them.
flags=(--antialiased --dilation 0.043 --for emission:sh-degree=0,iterations=12000)
if [ "${1:-}" = "--" ]; then
    shift
    flags=("$@")
fi
nightly="${NIGHTLY_DIR:-nightly}"

if [ ! -d "$data_dir" ]; then
    echo "nightly: the data folder $data_dir does not exist (give DATA_DIR, the folder of the datasets)" >&2
    exit 3
fi
datasets=()
for d in "$data_dir"/*/; do
    d="${d%/}"
    if [ -f "$d/transforms_train.json" ] && compgen -G "$d/lattice_*.json" > /dev/null; then
        datasets+=("$d")
    fi
done
if [ "${#datasets[@]}" -eq 0 ]; then
    echo "nightly: no lattice datasets in $data_dir (folders with transforms_train.json and lattice_<op>.json)" >&2
    exit 3
fi

mkdir -p "$nightly/history"
exec 9> "$nightly/lock"
if ! flock -n 9; then
    echo "nightly: another night is still running in $nightly (it holds $nightly/lock); this one stops" >&2
    exit 1
fi

if [ -n "${PHYSSPLAT:-}" ]; then
    physsplat="$PHYSSPLAT"
else
    cargo build --release --locked
    physsplat=target/release/physsplat
fi
# The build id that decides whether a trained scene and a scored operator are reused: the content
# (committed and not) of the code that training, rendering and scoring run and the compiler's
# version, so a night after
# commits elsewhere (the scheduler, the docs) trains and scores nothing again. Without git the
# benchmark falls back to the executable's SHA-256.
code=(Cargo.toml Cargo.lock src/train src/render src/scene src/math src/physics src/bench src/cli/bench.rs)
if [ -z "${PHYSSPLAT_BUILD_ID:-}" ] && tree="$(git ls-files -s -- "${code[@]}" 2> /dev/null)"; then
    PHYSSPLAT_BUILD_ID="code-$({ echo "$tree"; git diff HEAD -- "${code[@]}"; rustc -V 2> /dev/null || true; } | sha256sum | cut -c1-16)"
    export PHYSSPLAT_BUILD_ID
fi

# The newest earlier night is the baseline.
today="$(date +%F)"
previous=""
for h in $(ls -1 "$nightly/history" | sort -r); do
    if [ "$h" != "$today" ] && [ -f "$nightly/history/$h/results.json" ]; then
        previous="$nightly/history/$h/results.json"
        break
    fi
done
baseline=()
[ -n "$previous" ] && baseline=(--baseline "$previous")

status=0
"$physsplat" --progress plain bench lattice "${datasets[@]}" --out "$nightly/work" \
    "${baseline[@]}" "${flags[@]}" || status=$?
# A regression (5) still ran to the end and wrote its report: keep it in the history.
if [ "$status" -eq 0 ] || [ "$status" -eq 5 ]; then
    today="$(date +%F)"
    mkdir -p "$nightly/history/$today"
    cp "$nightly/work/results.json" "$nightly/work/table.md" "$nightly/history/$today/"
    echo "nightly: $nightly/history/$today/table.md${previous:+ (compared with $previous)}"
fi
exit "$status"
