// Tile counts in depth order: counts_sorted[j] = tile_counts[order[j]], the input of the prefix
// sum that gives each Gaussian (in depth order) its first slot in the tile-entry list.

struct Params {
    count: u32,
    row_threads: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> order: array<u32>;
@group(0) @binding(2) var<storage, read> tile_counts: array<u32>;
@group(0) @binding(3) var<storage, read_write> counts_sorted: array<u32>;

@compute @workgroup_size(256)
fn gather(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.y * p.row_threads + gid.x;
    if j >= p.count {
        return;
    }
    counts_sorted[j] = tile_counts[order[j]];
}
