#!/usr/bin/env bash
# The GPU checks, for a machine with a GPU and no Rust toolchain (no network either):
#
#   ci/gpu-check.sh --prepare   # here: builds the release binary and the library's test binary
#                               # into target/gpu-check/ (about 60 MiB together), to carry
#   ci/gpu-check.sh             # there: GPU tests on the real GPU, the solver and render
#                               # benchmarks against the CPU, an end-to-end 1M-Gaussian job
#                               # (simulated and rendered on the GPU); prints one table
#
# The Taichi and Warp peers (../shared/peers) are not run here: their wheels exceed what a
# device machine can be sent beside the binaries.
#
# There: a Vulkan loader must be installed (libvulkan1); the device machines of this project
# bring it as .deb files unpacked before the script runs. PHYSSPLAT_ADAPTER names the adapter the
# tests use (default: the first hardware GPU, found through `physsplat devices`).
# SIZES=small runs everything at lavapipe sizes, to try the script on a machine without a GPU.
set -euo pipefail
cd "$(dirname "$0")/.."
dir=target/gpu-check

if [ "${1:-}" = "--prepare" ]; then
    cargo build --release --locked
    bin=$(cargo test --release --locked --lib --no-run --message-format=json 2>/dev/null |
        python3 -c 'import json,sys
for l in sys.stdin:
    m = json.loads(l)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["kind"] == ["lib"]:
        print(m["executable"])' | tail -1)
    mkdir -p "$dir"
    cp target/release/physsplat "$dir/physsplat"
    cp "$bin" "$dir/lib-tests"
    strip "$dir/physsplat" "$dir/lib-tests" 2>/dev/null || true
    du -sh "$dir"
    exit 0
fi

# PHYSSPLAT_BIN and LIB_TESTS point elsewhere, e.g. at debug builds for a try with SIZES=small.
ps="${PHYSSPLAT_BIN:-$dir/physsplat}"
tests_bin="${LIB_TESTS:-$dir/lib-tests}"
[ -x "$ps" ] || { echo "no $ps: run ci/gpu-check.sh --prepare first" >&2; exit 1; }
if [ "${SIZES:-}" = "small" ]; then
    counts=(20000); width=320; height=180; job_count=20000; frames=4
    sim_sizes=(16:32); sim_cpu=16:32
else
    counts=(1000000 3000000); width=1920; height=1080; job_count=1000000; frames=300
    # The peers' standard problem, then 1M, 4M and 16M particles at 8 a cell.
    sim_sizes=(32:64 100:200 159:320 252:512); sim_cpu=100:200
fi
export PHYSSPLAT_ADAPTER="${PHYSSPLAT_ADAPTER:-}"
work=$(mktemp -d)
table=()
row() { table+=("$(printf '%-44s %s' "$1" "$2")"); }
elapsed() { local ms=$((($(date +%s%N) - $1) / 1000000)); printf '%d.%03d s' $((ms / 1000)) $((ms % 1000)); }

echo "== devices"
"$ps" devices

echo "== GPU tests"
adapter="${PHYSSPLAT_ADAPTER:-$("$ps" devices | sed -n 's/.*: adapter [0-9]*, \(.*\) (.*/\1/p' | head -1)}"
start=$(date +%s%N)
if PHYSSPLAT_ADAPTER="$adapter" "$tests_bin" gpu:: 2>&1 | tee "$work/tests.log" | grep -E "^test result"; then
    row "GPU tests ($adapter)" "$(grep -E '^test result' "$work/tests.log" | tail -1 | cut -c14-60)"
else
    row "GPU tests ($adapter)" "FAILED (see above)"
fi
row "  time" "$(elapsed "$start")"

for size in "${sim_sizes[@]}"; do
    echo "== bench sim: $size (cube side : grid nodes)"
    with_cpu=(); [ "$size" = "$sim_cpu" ] && with_cpu=(--with-cpu)
    PHYSSPLAT_ADAPTER="$adapter" "$ps" bench sim --sizes "$size" --backend gpu "${with_cpu[@]}" |
        tee "$work/sim-$size.txt" || { row "sim $size" "FAILED"; continue; }
    gpu_rate=$(awk '$1 == "gpu" {print $7; exit}' "$work/sim-$size.txt")
    n=$(awk '$1 == "gpu" {print $2; exit}' "$work/sim-$size.txt")
    cpu_rate=$(awk '$1 == "cpu" {print " , CPU " $7; exit}' "$work/sim-$size.txt")
    row "sim $n particles ($size)" "GPU $gpu_rate particle-substeps/s$cpu_rate"
    # Where the device's time goes: each kernel's share of a substep.
    row "  kernels" "$(sed -nE '/gpu kernels/{s/.*substeps\): //; s/ [0-9.]+ ms \(([0-9]+%)\)/ \1/g; s/; / of /; s/ in all/ a substep/; p}' "$work/sim-$size.txt")"
done

for n in "${counts[@]}"; do
    echo "== bench render: $n Gaussians at ${width}x${height}"
    PHYSSPLAT_ADAPTER="$adapter" "$ps" bench render --count "$n" --width "$width" --height "$height" \
        --repeats 10 --backend gpu --with-cpu | tee "$work/render-$n.txt"
    gpu_fps=$(awk '/^fps/ {print $2; exit}' "$work/render-$n.txt")
    cpu_fps=$(awk '/^fps/ {v=$2} END {print v}' "$work/render-$n.txt")
    psnr=$(awk '/^PSNR/ {print $2}' "$work/render-$n.txt")
    gpu_fps8=$(awk '/^8-bit/ {print $5; exit}' "$work/render-$n.txt")
    row "render $n @ ${width}x${height}" "GPU $gpu_fps fps ($gpu_fps8 in 8 bits), CPU $cpu_fps fps, PSNR $psnr dB"
    row "  kernels" "$(sed -nE '/^kernels/{s/.*frame: //; s/ [0-9.]+ ms \(([0-9]+%)\)/ \1/g; s/; / of /; s/ in all/ a frame/; p}' "$work/render-$n.txt")"
    # As a simulated job renders: the geometry is copied to the device every frame.
    PHYSSPLAT_ADAPTER="$adapter" "$ps" bench render --count "$n" --width "$width" --height "$height" \
        --repeats 10 --backend gpu --moving | tee "$work/render-moving-$n.txt"
    moving_fps=$(awk '/^fps/ {print $2; exit}' "$work/render-moving-$n.txt")
    upload=$(awk '/^upload/ {print $2; exit}' "$work/render-moving-$n.txt")
    row "render $n moving" "GPU $moving_fps fps, $upload MB a frame copied to the device"
done

# The host's side of a GPU job: writing a frame's Gaussians to MCAP on this machine's disk.
echo "== bench segment: $job_count Gaussians a frame"
# One writer and reader thread, then as many as the stages take here (a quarter of the CPUs).
for threads in 1 default; do
    flag=(); [ "$threads" = 1 ] && flag=(--file-threads 1)
    "$ps" bench segment --count "$job_count" --frames 12 --dir "$work" "${flag[@]}" | tee "$work/segment.txt"
    n=$(awk '/^bench segment/ {for (i = 1; i <= NF; i++) if ($i == "threads:") {print $(i + 1); exit}}' "$work/segment.txt")
    for precision in f32 f16; do
        row "segment, $precision, $n writer threads" "$(awk -v p="$precision" '$1 == p {print "write " $7 " s a frame (one thread alone " $2 "), " $6 " B a Gaussian, read " $8 " s a frame"}' "$work/segment.txt")"
    done
done

# The encode needs ffmpeg; without it the frames are kept and the encode is left out.
if command -v ffmpeg >/dev/null; then output="video = true"; else output=$'video = false\nkeep_frames = true'; fi
echo "== end to end: $job_count Gaussians, $frames frames (simulated and rendered on the GPU)"
cat >"$work/job.toml" <<TOML
[job]
name = "gpu-check"
[scene]
builtin = "ball"
count = $job_count
[camera]
width = $width
height = $height
[material]
model = "elastic"
E = 2e5
[simulation]
grid_resolution = 64
[output]
frames = $frames
fps = 30
$output
TOML
start=$(date +%s%N)
PHYSSPLAT_ADAPTER="$adapter" "$ps" run "$work/job.toml" --out "$work/out" --backend gpu >/dev/null 2>"$work/job.log" ||
    { tail -20 "$work/job.log"; row "end to end" "FAILED"; }
mapfile -t stages < <(python3 - "$work/out/gpu-check/manifest.json" <<'PY'

import json, sys
try:
    m = json.load(open(sys.argv[1]))
except Exception as e:
    print(f"end to end: no manifest ({e})"); sys.exit()
for stage, r in m.get("stages", {}).items():
    where = f" on {r['backend']} ({r.get('device')})" if r.get("backend") else ""
    print(f"{'  ' + stage:44} {r.get('seconds', 0):.1f} s{where}")
PY
)
table+=("${stages[@]}")
row "end to end, whole" "$(elapsed "$start")"
# Where each stage's time went, as the stages log it.
split() { grep -o "$1.*" "$work/job.log" | sed 's/\x1b\[[0-9;]*m//g' | tail -1; }
row "  simulate split" "$(split 'the backend computed')"
row "  render split" "$(split 'reading frames took' | sed 's/)$//')"

echo
echo "== summary"
printf '%s\n' "${table[@]}"
rm -rf "$work"
