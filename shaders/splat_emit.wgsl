// 3DGS `duplicateWithKeys`: the j-th Gaussian in depth order writes one (tile, Gaussian) entry
// per tile of its rectangle, from its slot offsets[j] on. Entries past the list's capacity are
// dropped; the host sees the total and renders again with room (the first frames only).
// Because Gaussians come in (depth, index) order, a stable sort by tile alone leaves each tile's
// list front to back with ties in input order, as the CPU's (depth, index) keys do.

struct Params {
    count: u32,
    row_threads: u32,
    tiles_x: u32,
    capacity: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> order: array<u32>;
@group(0) @binding(2) var<storage, read> offsets: array<u32>;
@group(0) @binding(3) var<storage, read> rects: array<vec4<u32>>;
@group(0) @binding(4) var<storage, read> tile_counts: array<u32>;
@group(0) @binding(5) var<storage, read_write> entry_tiles: array<u32>;
@group(0) @binding(6) var<storage, read_write> entry_splats: array<u32>;

@compute @workgroup_size(256)
fn emit(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.y * p.row_threads + gid.x;
    if j >= p.count {
        return;
    }
    let g = order[j];
    if tile_counts[g] == 0u {
        return;
    }
    let r = rects[g];
    var slot = offsets[j];
    // Past the capacity the frame is rendered again with more room: the rest of this splat's
    // slots are past it too, and its loop (thousands of tiles for a large splat) is left.
    for (var ty = r.y; ty < r.w; ty++) {
        for (var tx = r.x; tx < r.z; tx++) {
            if slot >= p.capacity {
                return;
            }
            entry_tiles[slot] = ty * p.tiles_x + tx;
            entry_splats[slot] = g;
            slot++;
        }
    }
}
