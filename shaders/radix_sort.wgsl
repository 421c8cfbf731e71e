// Stable LSD radix sort of (key, value) pairs, 4 bits a pass, for a pair count that only the
// GPU knows (an earlier kernel wrote it to `count[0]`; the host knows only the capacity).
//
// Why this shape: the host cannot size dispatches by a count it never reads, so every kernel is
// dispatched over a fixed number of workgroups G (from the capacity, at most 1024) and each
// workgroup reads the count and takes its own contiguous chunk of whole TILE-pair tiles of the
// first min(count, capacity) pairs. Workgroups past the end find an empty chunk and still take
// part (writing zero counts), so nothing depends on the count but the work done.
//
// Each pass (digit = (key >> shift) & mask) is three dispatches:
//   histogram:    every workgroup counts its chunk's digits into hist[digit * G + group].
//   scan_counts:  one workgroup scans the 16 G counters in that order (exclusively). Digit-major
//                 order makes hist[d * G + g] the number of pairs with a smaller digit plus those
//                 with digit d in earlier chunks: exactly where chunk g's d-pairs start.
//   scatter:      every workgroup walks its chunk tile by tile, in order, and sends each pair to
//                 start[digit] + (pairs of that digit earlier in the chunk). Walking tiles in
//                 order, each thread taking PER_THREAD consecutive pairs of the tile in order,
//                 and ranking by thread index keeps equal digits in input order, which is what
//                 makes the LSD passes compose into a sort.
//
// The rank within a tile comes from a workgroup scan of each thread's digit counts: 16 counters
// per thread, packed two 16-bit lanes to a u32 (a tile has at most 4096 pairs, so a lane never
// carries into its neighbour), 8 words a thread, 8.5 KiB of workgroup memory for the tile. The scan
// rakes: 16 segments of 16 threads a word scanned serially, then the segments' sums, three
// barriers in all (a Hillis–Steele tree takes 16, and a barrier is what a software adapter pays
// most for); a pair's rank is the count of its digit in earlier threads (the scan's inclusive
// result less the thread's own counts) plus that of its earlier pairs in the thread, and the
// words' totals advance the running starts. Sixteen pairs a thread scan sixteen times the pairs
// for the same barriers as one would (on lavapipe a quarter faster than eight: the barriers are
// what it pays for); the host may set 8 or 4 instead (`PHYSSPLAT_SORT_PAIRS`, src/gpu/sort.rs
// rewrites the PER_THREAD and TILE lines), for GPUs that want more workgroups a pass.
//
// Loops and barriers depend on the count, which is read from a storage buffer and so is not
// uniform to the shader compiler; `workgroupUniformLoad` makes it uniform across the workgroup,
// which it is (every thread reads the same word).

// Threads a workgroup, pairs each takes in a scatter tile, and pairs a tile.
const THREADS: u32 = 256u;
const PER_THREAD: u32 = 16u;
const TILE: u32 = 4096u; // THREADS * PER_THREAD
const DIGITS: u32 = 16u;
// u32 words of packed digit flags per thread: two 16-bit lanes each.
const WORDS: u32 = 8u;

struct Pass {
    // The digit of this pass: (key >> shift) & mask.
    shift: u32,
    mask: u32,
    // Workgroups every kernel but scan_counts is dispatched with.
    groups: u32,
    // Pairs the buffers hold; a larger count is clamped to it.
    capacity: u32,
}

// [start, end) of the pairs `group` owns among `n`: whole tiles, split evenly over the groups.
fn chunk(n: u32, group: u32, groups: u32) -> vec2u {
    let tiles = (n + TILE - 1u) / TILE;
    let per_group = (tiles + groups - 1u) / groups;
    let start = min(group * per_group * TILE, n);
    let end = min(start + per_group * TILE, n);
    return vec2u(start, end);
}

// --- histogram ------------------------------------------------------------------------------

@group(0) @binding(0) var<storage, read> h_count: array<u32>;
@group(0) @binding(1) var<uniform> h_pass: Pass;
@group(0) @binding(2) var<storage, read> h_keys: array<u32>;
@group(0) @binding(3) var<storage, read_write> h_hist: array<u32>;

var<workgroup> h_local: array<atomic<u32>, DIGITS>;

@compute @workgroup_size(256)
fn histogram(@builtin(workgroup_id) wid: vec3u, @builtin(local_invocation_index) lid: u32) {
    if lid < DIGITS {
        atomicStore(&h_local[lid], 0u);
    }
    workgroupBarrier();
    let n = min(h_count[0], h_pass.capacity);
    let range = chunk(n, wid.x, h_pass.groups);
    for (var i = range.x + lid; i < range.y; i += THREADS) {
        atomicAdd(&h_local[(h_keys[i] >> h_pass.shift) & h_pass.mask], 1u);
    }
    workgroupBarrier();
    if lid < DIGITS {
        h_hist[lid * h_pass.groups + wid.x] = atomicLoad(&h_local[lid]);
    }
}

// --- scan_counts: one workgroup ---------------------------------------------------------------

@group(0) @binding(0) var<uniform> s_pass: Pass;
@group(0) @binding(1) var<storage, read_write> s_hist: array<u32>;

var<workgroup> s_partial: array<u32, THREADS>;

@compute @workgroup_size(256)
fn scan_counts(@builtin(local_invocation_index) lid: u32) {
    // Each thread scans a contiguous run of the 16 G counters serially (at most 64 of them);
    // the workgroup scans the runs' sums.
    let counters = DIGITS * s_pass.groups;
    let per_thread = (counters + THREADS - 1u) / THREADS;
    let start = min(lid * per_thread, counters);
    let end = min(start + per_thread, counters);
    var sum = 0u;
    for (var i = start; i < end; i++) {
        sum += s_hist[i];
    }
    var acc = sum;
    s_partial[lid] = acc;
    workgroupBarrier();
    for (var offset = 1u; offset < THREADS; offset <<= 1u) {
        var left = 0u;
        if lid >= offset {
            left = s_partial[lid - offset];
        }
        workgroupBarrier();
        acc += left;
        s_partial[lid] = acc;
        workgroupBarrier();
    }
    var running = acc - sum;
    for (var i = start; i < end; i++) {
        let c = s_hist[i];
        s_hist[i] = running;
        running += c;
    }
}

// --- scatter ----------------------------------------------------------------------------------

@group(0) @binding(0) var<storage, read> c_count: array<u32>;
@group(0) @binding(1) var<uniform> c_pass: Pass;
@group(0) @binding(2) var<storage, read> c_keys: array<u32>;
@group(0) @binding(3) var<storage, read> c_values: array<u32>;
@group(0) @binding(4) var<storage, read> c_starts: array<u32>;
@group(0) @binding(5) var<storage, read_write> c_out_keys: array<u32>;
@group(0) @binding(6) var<storage, read_write> c_out_values: array<u32>;

var<workgroup> c_n: u32;
// Where this chunk's next pair of each digit goes.
var<workgroup> c_running: array<u32, DIGITS>;
// Packed digit counts of the threads, word-major and padded by one word a segment of SEG
// threads (word w of thread t at flag_index(w, t)), so the threads that rake one segment each
// read different banks of workgroup memory.
const SEG: u32 = 16u;
const SEGS: u32 = 16u; // THREADS / SEG
const PADDED: u32 = 272u; // THREADS + SEGS
var<workgroup> c_flags: array<u32, 2176>; // WORDS * PADDED
// Per word: each segment's exclusive prefix, then the tile's totals.
var<workgroup> c_segments: array<u32, 128>; // WORDS * SEGS
var<workgroup> c_totals: array<u32, WORDS>;

fn flag_index(w: u32, t: u32) -> u32 {
    return w * PADDED + t + t / SEG;
}

@compute @workgroup_size(256)
fn scatter(@builtin(workgroup_id) wid: vec3u, @builtin(local_invocation_index) lid: u32) {
    if lid == 0u {
        c_n = min(c_count[0], c_pass.capacity);
    }
    if lid < DIGITS {
        c_running[lid] = c_starts[lid * c_pass.groups + wid.x];
    }
    // Also the barrier that publishes c_running.
    let n = workgroupUniformLoad(&c_n);
    let range = chunk(n, wid.x, c_pass.groups);
    for (var base = range.x; base < range.y; base += TILE) {
        let first = base + lid * PER_THREAD;
        var keys: array<u32, PER_THREAD>;
        var values: array<u32, PER_THREAD>;
        var digits: array<u32, PER_THREAD>;
        var mine: array<u32, WORDS>;
        for (var j = 0u; j < PER_THREAD; j++) {
            let i = first + j;
            if i < range.y {
                keys[j] = c_keys[i];
                values[j] = c_values[i];
                let digit = (keys[j] >> c_pass.shift) & c_pass.mask;
                digits[j] = digit;
                // Every word, selected by the digit's: a private array indexed by a value
                // known only at run time lives in slow local memory on a GPU; one indexed by
                // the counter of an unrolled loop stays in registers.
                let one = 1u << ((digit & 1u) * 16u);
                for (var w = 0u; w < WORDS; w++) {
                    mine[w] += select(0u, one, w == digit >> 1u);
                }
            }
        }
        for (var w = 0u; w < WORDS; w++) {
            c_flags[flag_index(w, lid)] = mine[w];
        }
        workgroupBarrier();
        // A raking scan, three barriers instead of a tree's sixteen: 128 threads each scan one
        // segment of 16 threads' words in place, 8 threads scan the segments' sums.
        if lid < WORDS * SEGS {
            let w = lid / SEGS;
            let first_thread = (lid % SEGS) * SEG;
            var acc = 0u;
            for (var k = 0u; k < SEG; k++) {
                let at = flag_index(w, first_thread + k);
                acc += c_flags[at];
                c_flags[at] = acc;
            }
            c_segments[lid] = acc;
        }
        workgroupBarrier();
        if lid < WORDS {
            var acc = 0u;
            for (var k = 0u; k < SEGS; k++) {
                let sum = c_segments[lid * SEGS + k];
                c_segments[lid * SEGS + k] = acc;
                acc += sum;
            }
            c_totals[lid] = acc;
        }
        workgroupBarrier();
        // Counts of each digit in earlier threads (the inclusive prefix less the thread's own),
        // then in this thread's earlier pairs.
        var before: array<u32, WORDS>;
        for (var w = 0u; w < WORDS; w++) {
            let inclusive = c_flags[flag_index(w, lid)] + c_segments[w * SEGS + lid / SEG];
            before[w] = inclusive - mine[w];
        }
        for (var j = 0u; j < PER_THREAD; j++) {
            if first + j < range.y {
                let digit = digits[j];
                let lane = (digit & 1u) * 16u;
                var packed = 0u;
                for (var w = 0u; w < WORDS; w++) {
                    let here = w == digit >> 1u;
                    packed = select(packed, before[w], here);
                    before[w] += select(0u, 1u << lane, here);
                }
                let rank = (packed >> lane) & 0xffffu;
                let dst = c_running[digit] + rank;
                c_out_keys[dst] = keys[j];
                c_out_values[dst] = values[j];
            }
        }
        workgroupBarrier();
        if lid < DIGITS {
            let totals = c_totals[lid >> 1u];
            c_running[lid] += (totals >> ((lid & 1u) * 16u)) & 0xffffu;
        }
        workgroupBarrier();
    }
}

// --- copy_back: after an odd number of passes, the sorted pairs are in the scratch buffers ----

@group(0) @binding(0) var<storage, read> k_count: array<u32>;
@group(0) @binding(1) var<uniform> k_pass: Pass;
@group(0) @binding(2) var<storage, read> k_keys: array<u32>;
@group(0) @binding(3) var<storage, read> k_values: array<u32>;
@group(0) @binding(4) var<storage, read_write> k_out_keys: array<u32>;
@group(0) @binding(5) var<storage, read_write> k_out_values: array<u32>;

@compute @workgroup_size(256)
fn copy_back(@builtin(workgroup_id) wid: vec3u, @builtin(local_invocation_index) lid: u32) {
    // Only the first `count` pairs: a whole-buffer copy would overwrite the caller's pairs past
    // the count with whatever the scratch buffers held there.
    let n = min(k_count[0], k_pass.capacity);
    let range = chunk(n, wid.x, k_pass.groups);
    for (var i = range.x + lid; i < range.y; i += THREADS) {
        k_out_keys[i] = k_keys[i];
        k_out_values[i] = k_values[i];
    }
}
