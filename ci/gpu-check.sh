#!/usr/bin/env bash
# The GPU checks, for a machine with a GPU and no Rust toolchain (no network either):
#
#   ci/gpu-check.sh --prepare   # here: builds the release binary and the library's test binary
#                               # into target/gpu-check/ (about 30 MiB together) with the peer
#                               # benchmarks' scripts, the Vulkan loader's .deb files in .gl/,
#                               # and the wheels that travel (the peers, ffmpeg) cut into parts
#                               # of 56 MiB, target/gpu-peers/part-K-of-N
#   ci/gpu-check.sh --stash     # there, once a part: keeps the parts sent in target/gpu-stash
#   ci/gpu-check.sh             # there: GPU tests on the real GPU (with the largest gaps
#                               # from the CPU they print), the solver and render
#                               # benchmarks against the CPU, the Taichi and Warp peers on CUDA
#                               # beside the solver's benchmark, an end-to-end 1M-Gaussian job
#                               # (simulated and rendered on the GPU, encoded); prints one table
#
# The wheels (Taichi 1.7.4, Warp 1.20.1, imageio-ffmpeg's static ffmpeg 4.2.2: about 225 MiB)
# are larger than one transfer of 64 MiB to the machine can hold beside the binaries, so they go
# first, a part a transfer, to the same machine: with each part, `ci/gpu-check.sh --stash`;
# then, with target/gpu-check and .gl, the checks:
#
#   for f in .gl/*.deb; do dpkg -x $f /; done; ldconfig
#   SUMMARY=$OUT/summary.txt ci/gpu-check.sh 2>&1 | tee $OUT/log
#
# Without every part there, the checks run without the peers (and without an encode, where the
# machine has no ffmpeg) and the table says so. Each check has a time limit, so that one slow
# check cannot stop the others.
#
# There: a Vulkan loader must be installed (libvulkan1), as the .gl files bring it where it is
# not. PHYSSPLAT_ADAPTER names the adapter the tests use (default: the first hardware GPU, found
# through `physsplat devices`). SIZES=small runs everything at lavapipe sizes, the peers on the
# CPU, to try the script on a machine without a GPU (with the peers importable by python3, e.g.
# from a virtual environment). GPU_TESTS=0 leaves the GPU tests out; GPU_TESTS_LOG=FILE sums up
# the output of an earlier run of them (a gpu-tests.log) instead of running them.
set -euo pipefail
cd "$(dirname "$0")/.."
dir=target/gpu-check
peers_src="${PEERS_DIR:-../shared/peers}"
# What travels as wheels: the peers, the one dependency the machine's Python lacks (dill), and
# a static ffmpeg with libx264 (imageio-ffmpeg's), for the end-to-end job's encode.
wheels_there=(taichi==1.7.4 warp-lang==1.20.1 dill==0.4.1 imageio-ffmpeg==0.4.9)
# Where the parts gather there: ignored files of the checkout stay between transfers.
stash=$PWD/target/gpu-stash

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
    mkdir -p "$dir/peers"
    cp "$peers_src/taichi_mpm3d.py" "$peers_src/warp_mpm3d.py" "$dir/peers/"
    du -sh "$dir"
    # The Vulkan loader and GL's libraries as amd64 .deb files, for a machine that lacks them.
    rm -rf .gl; mkdir -p .gl /tmp/amd64/partial
    apt_opts=(-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=/tmp/amd64)
    apt-get "${apt_opts[@]}" update -qq
    (cd .gl && apt-get "${apt_opts[@]}" download -qq libvulkan1 libegl1 libglvnd0 libopengl0 libgl1 libglx0 libgles2)
    du -sh .gl
    # The wheels for the machine's Python (3.12), in one tar cut into parts that fit in a
    # transfer beside the working tree.
    wheels=$(mktemp -d)
    python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
        --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
        --platform manylinux2014_x86_64 --platform manylinux2010_x86_64 --platform manylinux1_x86_64 \
        -d "$wheels" "${wheels_there[@]}"
    rm -rf target/gpu-peers; mkdir -p target/gpu-peers
    tar -C "$wheels" -cf - . | split -b 56M -a 1 -d - target/gpu-peers/part-
    rm -rf "$wheels"
    parts=(target/gpu-peers/part-*)
    for i in "${!parts[@]}"; do
        mv "${parts[$i]}" "target/gpu-peers/part-$((i + 1))-of-${#parts[@]}"
    done
    ls -l target/gpu-peers
    exit 0
fi

if [ "${1:-}" = "--stash" ]; then
    mkdir -p "$stash"
    cp -v target/gpu-peers/part-* "$stash/"
    exit 0
fi

# PHYSSPLAT_BIN and LIB_TESTS point elsewhere, e.g. at debug builds for a try with SIZES=small.
ps="${PHYSSPLAT_BIN:-$dir/physsplat}"
tests_bin="${LIB_TESTS:-$dir/lib-tests}"
[ -x "$ps" ] || { echo "no $ps: run ci/gpu-check.sh --prepare first" >&2; exit 1; }
if [ "${SIZES:-}" = "small" ]; then
    counts=(20000); width=320; height=180; job_count=20000; frames=4
    sim_sizes=(16:32); sim_cpu=16:32; peer_sizes=(16:32); peer_arch=cpu
else
    counts=(1000000 3000000); width=1920; height=1080; job_count=1000000; frames=300
    # The peers' standard problem, then 1M, 4M and 16M particles at 8 a cell. The largest grid
    # is 504³, not 512³: its 16-byte nodes would need 2 GiB in one binding, one byte more than
    # wgpu binds on Vulkan (2³¹ - 1).
    sim_sizes=(32:64 100:200 159:320 252:504); sim_cpu=100:200
    # The peers at the standard problem and at 1M particles.
    peer_sizes=(32:64 100:200); peer_arch=cuda
fi
export PHYSSPLAT_ADAPTER="${PHYSSPLAT_ADAPTER:-}"
work=$(mktemp -d)
table=()
# Each row is also appended to $SUMMARY as it is made, so a run stopped at its limit keeps the
# rows it reached (give a path under the device's $OUT).
summary="${SUMMARY:-$work/summary.txt}"
row() { table+=("$(printf '%-44s %s' "$1" "$2")"); printf '%s\n' "${table[-1]}" >>"$summary"; }
elapsed() { local ms=$((($(date +%s%N) - $1) / 1000000)); printf '%d.%03d s' $((ms / 1000)) $((ms % 1000)); }

echo "== devices"
# In containers NVIDIA's runtime may put its Vulkan driver's manifest where the loader does not
# look; name it when no hardware adapter shows up without it.
nvidia_icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
seen=$("$ps" devices 2>&1 || true)
if [ -z "${VK_DRIVER_FILES:-}" ] && [ -e "$nvidia_icd" ] && ! grep -qE "(Discrete|Integrated|Virtual)Gpu, driver" <<<"$seen"; then
    echo "no hardware adapter: VK_DRIVER_FILES=$nvidia_icd"
    export VK_DRIVER_FILES=$nvidia_icd
fi
"$ps" devices

echo "== GPU tests"
adapter="${PHYSSPLAT_ADAPTER:-$("$ps" devices | sed -n 's/.*: adapter [0-9]*, \(.*\) (.*/\1/p' | head -1)}"
start=$(date +%s%N)
if [ "${GPU_TESTS:-1}" = 0 ]; then
    # tests/gpu_check.rs, which runs the rest of this script under `cargo test`.
    row "GPU tests ($adapter)" "not run (GPU_TESTS=0)"
else
    # --nocapture: the tests print their gaps from the CPU, which the table sums up. With
    # GPU_TESTS_LOG, the output of an earlier run is summed up instead (tests/gpu_check.rs).
    if [ -n "${GPU_TESTS_LOG:-}" ]; then
        cp "$GPU_TESTS_LOG" "$work/tests.log"
        row "GPU tests ($adapter)" "from $GPU_TESTS_LOG: $(grep -E '^test result' "$work/tests.log" | tail -1 | cut -c14-60)"
    elif PHYSSPLAT_ADAPTER="$adapter" timeout 240 "$tests_bin" gpu:: --nocapture >"$work/tests.log" 2>&1; then
        row "GPU tests ($adapter)" "$(grep -E '^test result' "$work/tests.log" | tail -1 | cut -c14-60)"
        row "  time" "$(elapsed "$start")"
    else
        grep -E "^test .* FAILED|panicked|^test result" "$work/tests.log" | head -40
        row "GPU tests ($adapter)" "FAILED: $(grep -cE '^test .* FAILED' "$work/tests.log") tests (listed above)"
    fi
    # The whole output beside the summary (under the device's $OUT when SUMMARY is there).
    cp "$work/tests.log" "$(dirname "$summary")/gpu-tests.log" 2>/dev/null || true
    # The largest of each gap the solver's parity tests print ("name: Gap { x: 1e-6, ... }"),
    # apart for the runs given a hardware GPU's rounding on top (`with_hardware_rounding`).
    gaps() {
        grep -E ": Gap \{" "$work/tests.log" | grep $1 "rounded as a GPU may" | awk '
            { for (i = 1; i < NF; i++) { k = $i; sub(/:$/, "", k); v = $(i + 1); sub(/[,}]$/, "", v)
                if (k ~ /^(x|f|c|v|plastic)$/ && v + 0 > m[k]) m[k] = v + 0 } }
            END { printf "x %.1e dx, F %.1e, C %.1e, v %.1e, plastic %.1e", m["x"], m["f"], m["c"], m["v"], m["plastic"] }'
    }
    row "  MPM parity, largest gaps" "$(gaps -v) (bounds 1e-5, 1e-4, 5e-4, 1e-4, 1e-3)"
    row "    with a GPU's rounding added" "$(gaps "")"
    # The render tests print "PSNR 139.4 dB, largest difference 5.4e-7, 0 channels over 1e-3".
    row "  render parity" "$(grep -E '^PSNR [0-9.]+ dB' "$work/tests.log" | awk '
        { p = $2 + 0; d = $6; sub(/,$/, "", d); d += 0; o += $7; n++
          if (n == 1 || p < lo) lo = p; if (d > hi) hi = d }
        END { printf "lowest PSNR %.1f dB, largest difference %.1e, %d channels over their bounds in %d images", lo, hi, o, n }')"
fi

declare -A sim_rate
for size in "${sim_sizes[@]}"; do
    echo "== bench sim: $size (cube side : grid nodes)"
    with_cpu=(); [ "$size" = "$sim_cpu" ] && with_cpu=(--with-cpu)
    PHYSSPLAT_ADAPTER="$adapter" timeout 150 "$ps" bench sim --sizes "$size" --backend gpu "${with_cpu[@]}" |
        tee "$work/sim-$size.txt" || { row "sim $size" "FAILED (or past its 150 s)"; continue; }
    gpu_rate=$(awk '$1 == "gpu" {print $7; exit}' "$work/sim-$size.txt")
    sim_rate[$size]=$gpu_rate
    n=$(awk '$1 == "gpu" {print $2; exit}' "$work/sim-$size.txt")
    cpu_rate=$(awk '$1 == "cpu" {print " , CPU " $7; exit}' "$work/sim-$size.txt")
    row "sim $n particles ($size)" "GPU $gpu_rate particle-substeps/s$cpu_rate"
    # Where the device's time goes: each kernel's share of a substep.
    row "  kernels" "$(sed -nE '/gpu kernels/{s/.*substeps\): //; s/ [0-9.]+ ms \(([0-9]+%)\)/ \1/g; s/; / of /; s/ in all/ a substep/; p}' "$work/sim-$size.txt")"
done

# The sort's tiles at 8 pairs a thread against the default 16 (the same order, other speeds):
# at 1M particles here, at the most Gaussians below.
size=${sim_sizes[1]:-${sim_sizes[0]}}
echo "== bench sim: $size with PHYSSPLAT_SORT_PAIRS=8"
if PHYSSPLAT_SORT_PAIRS=8 PHYSSPLAT_ADAPTER="$adapter" timeout 150 "$ps" bench sim --sizes "$size" --backend gpu |
    tee "$work/sim-8-$size.txt"; then
    sort_ms() { grep -o ' sort [0-9.]* ms' "$1" | head -1 | sed 's/^ //'; }
    row "  sort, 8 pairs a thread ($size)" "GPU $(awk '$1 == "gpu" {print $7; exit}' "$work/sim-8-$size.txt") particle-substeps/s, $(sort_ms "$work/sim-8-$size.txt") a substep against $(sort_ms "$work/sim-$size.txt")"
else
    row "  sort, 8 pairs a thread ($size)" "FAILED (or past its 150 s)"
fi

# The peers of ../shared/peers on the same problem, their wheels gathered by --stash.
echo "== peers on $peer_arch beside bench sim --backend gpu"
peer_path=""
parts=("$stash"/part-*-of-*)
if [ -e "${parts[0]}" ]; then
    want=${parts[0]##*-of-}
    if [ "${#parts[@]}" = "$want" ]; then
        rm -rf "$stash/wheels" "$stash/site"; mkdir -p "$stash/wheels"
        for k in $(seq 1 "$want"); do cat "$stash/part-$k-of-$want"; done | tar -x -C "$stash/wheels"
        # One wheel at a time, so that one the machine refuses leaves the others installed.
        for wheel in "$stash"/wheels/*.whl; do
            python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
                --target "$stash/site" "$wheel" || echo "cannot install $(basename "$wheel") here"
        done
        peer_path="$stash/site"
    else
        echo "only ${#parts[@]} of the $want parts of the peers' wheels are in $stash"
    fi
fi
peer_run() { # peer, particles, grid, warm-up, substeps
    local script=$dir/peers/$1_mpm3d.py flag=(--arch "$peer_arch")
    [ "$1" = warp ] && flag=(--device "$([ "$peer_arch" = cuda ] && echo cuda:0 || echo cpu)")
    PYTHONPATH="$peer_path${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1 timeout 150 python3 "$script" \
        --n-particles "$2" --n-grid "$3" --warmup "$4" --substeps "$5" --repeats 3 "${flag[@]}" \
        >"$work/peer-$1-$2.txt" 2>&1 || { tail -5 "$work/peer-$1-$2.txt"; return 1; }
    grep -E "state check|RESULT" "$work/peer-$1-$2.txt" >&2
    sed -nE 's/^RESULT .*median_particle_substeps_per_s=([^ ]+).*/\1/p' "$work/peer-$1-$2.txt"
}
for size in "${peer_sizes[@]}"; do
    side=${size%%:*}; grid=${size##*:}; n=$((side * side * side))
    # The bench's own warm-up and window lengths by size.
    if [ "$side" -le 32 ]; then warm=20 steps=100; elif [ "$side" -le 50 ]; then warm=10 steps=30; else warm=5 steps=10; fi
    ours=${sim_rate[$size]:-}
    cells=()
    for peer in taichi warp; do
        if ! PYTHONPATH="$peer_path${PYTHONPATH:+:$PYTHONPATH}" python3 -c "import $peer" 2>/dev/null; then
            cells+=("$peer not installed (see --stash)"); continue
        fi
        rate=$(peer_run "$peer" "$n" "$grid" "$warm" "$steps") && [ -n "$rate" ] || { cells+=("$peer FAILED"); continue; }
        ratio=""
        [ -n "$ours" ] && ratio=$(awk -v a="$ours" -v b="$rate" 'BEGIN { printf " (physsplat %.1fx)", a / b }')
        cells+=("$peer $rate$ratio")
    done
    row "peers $n particles ($size), $peer_arch" "$(IFS=';'; echo "${cells[*]}" | sed 's/;/, /g')"
done

for n in "${counts[@]}"; do
    echo "== bench render: $n Gaussians at ${width}x${height}"
    PHYSSPLAT_ADAPTER="$adapter" timeout 150 "$ps" bench render --count "$n" --width "$width" --height "$height" \
        --repeats 10 --backend gpu --with-cpu | tee "$work/render-$n.txt" ||
        { row "render $n @ ${width}x${height}" "FAILED (or past its 150 s)"; continue; }
    gpu_fps=$(awk '/^fps/ {print $2; exit}' "$work/render-$n.txt")
    cpu_fps=$(awk '/^fps/ {v=$2} END {print v}' "$work/render-$n.txt")
    psnr=$(awk '/^PSNR/ {print $2}' "$work/render-$n.txt")
    gpu_fps8=$(awk '/^8-bit/ {print $5; exit}' "$work/render-$n.txt")
    row "render $n @ ${width}x${height}" "GPU $gpu_fps fps ($gpu_fps8 in 8 bits), CPU $cpu_fps fps, PSNR $psnr dB"
    row "  kernels" "$(sed -nE '/^kernels/{s/.*frame: //; s/ [0-9.]+ ms \(([0-9]+%)\)/ \1/g; s/; / of /; s/ in all/ a frame/; p}' "$work/render-$n.txt")"
    # As a simulated job renders: the geometry is copied to the device every frame.
    PHYSSPLAT_ADAPTER="$adapter" timeout 150 "$ps" bench render --count "$n" --width "$width" --height "$height" \
        --repeats 10 --backend gpu --moving | tee "$work/render-moving-$n.txt" ||
        { row "render $n moving" "FAILED (or past its 150 s)"; continue; }
    moving_fps=$(awk '/^fps/ {print $2; exit}' "$work/render-moving-$n.txt")
    upload=$(awk '/^upload/ {print $2; exit}' "$work/render-moving-$n.txt")
    row "render $n moving" "GPU $moving_fps fps, $upload MB a frame copied to the device"
    [ "$n" = "${counts[-1]}" ] || continue
    PHYSSPLAT_SORT_PAIRS=8 PHYSSPLAT_ADAPTER="$adapter" timeout 150 "$ps" bench render --count "$n" \
        --width "$width" --height "$height" --repeats 10 --backend gpu | tee "$work/render-8-$n.txt" ||
        { row "  sort, 8 pairs a thread" "FAILED (or past its 150 s)"; continue; }
    sorts() { grep -oE '(depth|tile) sort [0-9.]+ ms' "$1" | paste -sd, | sed 's/,/, /'; }
    row "  sort, 8 pairs a thread" "GPU $(awk '/^fps/ {print $2; exit}' "$work/render-8-$n.txt") fps, $(sorts "$work/render-8-$n.txt") against $(sorts "$work/render-$n.txt")"
done

# The host's side of a GPU job: writing a frame's Gaussians to MCAP on this machine's disk.
echo "== bench segment: $job_count Gaussians a frame"
# One writer and reader thread, as many as the stages take here (a quarter of the CPUs, at most
# 4), and 8: whether more writers than the default would keep up with the GPU's frames.
for threads in 1 default 8; do
    flag=(); [ "$threads" != default ] && flag=(--file-threads "$threads")
    timeout 120 "$ps" bench segment --count "$job_count" --frames 12 --dir "$work" "${flag[@]}" |
        tee "$work/segment.txt" || { row "segment, $threads writer threads" "FAILED (or past its 120 s)"; continue; }
    n=$(awk '/^bench segment/ {for (i = 1; i <= NF; i++) if ($i == "threads:") {print $(i + 1); exit}}' "$work/segment.txt")
    for precision in f32 f16; do
        row "segment, $precision, $n writer threads" "$(awk -v p="$precision" '$1 == p {print "write " $7 " s a frame (one thread alone " $2 "), " $6 " B a Gaussian, read " $8 " s a frame"}' "$work/segment.txt")"
    done
done

# The encode needs ffmpeg: the machine's, else the one that came with the wheels, else none (the
# frames are kept and the encode is left out).
carried_ffmpeg=$(ls "$stash"/site/imageio_ffmpeg/binaries/ffmpeg-* 2>/dev/null | head -1 || true)
if ! command -v ffmpeg >/dev/null && [ -n "$carried_ffmpeg" ]; then
    mkdir -p "$stash/bin"; chmod +x "$carried_ffmpeg"; ln -sf "$carried_ffmpeg" "$stash/bin/ffmpeg"
    export PATH="$stash/bin:$PATH"
fi
if command -v ffmpeg >/dev/null; then
    output="video = true"
    row "  ffmpeg" "$(command -v ffmpeg): $(ffmpeg -version | head -1 | cut -d" " -f1-3)"
else
    output=$'video = false\nkeep_frames = true'
    row "  ffmpeg" "none: the frames are kept, the encode is left out"
fi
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
PHYSSPLAT_ADAPTER="$adapter" timeout 300 "$ps" run "$work/job.toml" --out "$work/out" --backend gpu >/dev/null 2>"$work/job.log" ||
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
for line in "${stages[@]}"; do table+=("$line"); printf '%s\n' "$line" >>"$summary"; done
row "end to end, whole" "$(elapsed "$start")"
# Where each stage's time went, as the stages log it.
split() { grep -o "$1.*" "$work/job.log" | sed 's/\x1b\[[0-9;]*m//g' | tail -1; }
row "  simulate split" "$(split 'the backend computed')"
row "  render split" "$(split 'reading frames took' | sed 's/)$//')"

echo
echo "== summary"
printf '%s\n' "${table[@]}"
rm -rf "$work"
