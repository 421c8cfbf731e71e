#!/usr/bin/env bash
# Digest of what a physsplat binary writes, for checking that a change keeps outputs bit for bit:
# runs the simulate and render stages of every spec in SPECS_DIR and a short training run, then
# lists the SHA-256 of every PNG frame, every MCAP message payload (by file, topic, sequence and log
# time) and the trained PLY. Attachments and metadata (the spec text, versions, backend names) are
# listed on separate ATTACH/META lines, so a comparison can leave them out.
#
#   ci/output-digest.sh OLD_BINARY /tmp/old SPECS_DIR
#   ci/output-digest.sh target/release/physsplat /tmp/new SPECS_DIR
#   diff <(grep -v '^ATTACH\|^META' /tmp/old/DIGEST) <(grep -v '^ATTACH\|^META' /tmp/new/DIGEST)
#
# SPECS_DIR is a copy of jobs/ taken before the change (the specs themselves may change with it).
# Needs the `mcap` Python package (`pip install mcap`) and ../shared/data for the fruit scene and
# the training dataset (missing inputs show as non-zero rc lines).
set -uo pipefail
bin=$(realpath "$1"); out=$(realpath -m "$2"); specs=$(realpath "$3")
here=$(cd "$(dirname "$0")" && pwd)
data=${PHYSSPLAT_DATA:-$here/../../shared/data}
mkdir -p "$out"
for spec in "$specs"/*.toml; do
    name=$(basename "$spec" .toml)
    "$bin" --progress none simulate "$spec" --out "$out/jobs" >/dev/null 2>"$out/$name.sim.err"
    echo "$name simulate rc=$?"
    "$bin" --progress none render "$spec" --out "$out/jobs" >/dev/null 2>"$out/$name.render.err"
    echo "$name render rc=$?"
done
"$bin" --progress none train "$data/lattice/suzanne" --out "$out/suzanne.ply" --iterations 300 \
    --aniso-weight 1 >/dev/null 2>"$out/train.err"
echo "train rc=$?"
python3 "$here/output_digest.py" "$out" >"$out/DIGEST"
wc -l "$out/DIGEST"
