// Exclusive prefix sum of u32 (sums wrap modulo 2^32), as a multi-level scan-then-propagate.
//
// Why this shape: a workgroup can only synchronise with itself, so one dispatch can scan no
// more than one workgroup's block. Each level scans blocks of BLOCK values independently and
// writes every block's total; the host records the same kernel again on those totals (BLOCK
// times fewer values) until a single block remains, whose total is the grand total. Then
// `add_block_offsets` walks back down, adding each block's scanned total to its values. With
// BLOCK = 1024 four levels cover any buffer a storage binding can hold, and every level but the
// first is tiny, so the cost is about two reads and two writes of the data.
//
// Each thread owns PER_THREAD consecutive values: it sums them serially (cheap, in registers),
// the workgroup scans the 256 per-thread sums (Hillis–Steele: log2(256) = 8 steps, which needs
// no more than one 1 KiB array since every step reads, syncs, then writes), and each thread
// writes its values back offset by what came before it.
//
// Blocks can outnumber the per-dimension dispatch limit (65535 on most adapters), so the host
// dispatches a 2D grid and the block index is rebuilt as y * x_count + x; surplus workgroups of
// the last row return at once (uniformly: the whole workgroup takes the same branch).

const WG: u32 = 256u;
const PER_THREAD: u32 = 4u;
const BLOCK: u32 = 1024u; // WG * PER_THREAD

struct Level {
    // Values at this level.
    n: u32,
    // Blocks at this level: ceil(n / BLOCK), at least 1.
    blocks: u32,
    _pad0: u32,
    _pad1: u32,
}

// The per-thread sums, scanned in place.
var<workgroup> partial: array<u32, WG>;

// Inclusive scan of one u32 per thread across the workgroup; returns this thread's result.
fn workgroup_inclusive_scan(lid: u32, value: u32) -> u32 {
    var acc = value;
    partial[lid] = acc;
    workgroupBarrier();
    for (var offset = 1u; offset < WG; offset <<= 1u) {
        var left = 0u;
        if lid >= offset {
            left = partial[lid - offset];
        }
        workgroupBarrier();
        acc += left;
        partial[lid] = acc;
        workgroupBarrier();
    }
    return acc;
}

fn block_index(wid: vec3u, groups: vec3u) -> u32 {
    return wid.y * groups.x + wid.x;
}

// --- scan_blocks: scan each block, write its total ---------------------------------------

@group(0) @binding(0) var<storage, read> scan_in: array<u32>;
@group(0) @binding(1) var<storage, read_write> scan_out: array<u32>;
@group(0) @binding(2) var<storage, read_write> block_totals: array<u32>;
@group(0) @binding(3) var<uniform> scan_level: Level;

@compute @workgroup_size(256)
fn scan_blocks(
    @builtin(workgroup_id) wid: vec3u,
    @builtin(num_workgroups) groups: vec3u,
    @builtin(local_invocation_index) lid: u32,
) {
    let block = block_index(wid, groups);
    if block >= scan_level.blocks {
        return;
    }
    let n = scan_level.n;
    let first = block * BLOCK + lid * PER_THREAD;
    // Exclusive sums within this thread's values, and their total.
    var before: array<u32, PER_THREAD>;
    var sum = 0u;
    for (var k = 0u; k < PER_THREAD; k++) {
        let i = first + k;
        before[k] = sum;
        if i < n {
            sum += scan_in[i];
        }
    }
    let inclusive = workgroup_inclusive_scan(lid, sum);
    let offset = inclusive - sum;
    for (var k = 0u; k < PER_THREAD; k++) {
        let i = first + k;
        if i < n {
            scan_out[i] = offset + before[k];
        }
    }
    if lid == WG - 1u {
        block_totals[block] = inclusive;
    }
}

// --- add_block_offsets: add each block's scanned total to its values -----------------------

@group(0) @binding(0) var<storage, read_write> add_data: array<u32>;
@group(0) @binding(1) var<storage, read> add_offsets: array<u32>;
@group(0) @binding(2) var<uniform> add_level: Level;

@compute @workgroup_size(256)
fn add_block_offsets(
    @builtin(workgroup_id) wid: vec3u,
    @builtin(num_workgroups) groups: vec3u,
    @builtin(local_invocation_index) lid: u32,
) {
    let block = block_index(wid, groups);
    // Block 0's offset is 0 by definition.
    if block >= add_level.blocks || block == 0u {
        return;
    }
    let offset = add_offsets[block];
    for (var k = 0u; k < PER_THREAD; k++) {
        let i = block * BLOCK + k * WG + lid;
        if i < add_level.n {
            add_data[i] += offset;
        }
    }
}
