// At the end of each frame the particle arrays are put in the order of their cells: a stable
// sort of (base cell, particle) pairs of the current positions, then every array gathered in
// the sorted order. The next frame's per-particle passes then read a cell's particles, and the
// grid nodes they reach, from neighbouring addresses, which a trained scene's order (that of
// its training history) never gives. A state already in this order keeps it (the sort is
// stable), so a state read back after a frame and loaded again continues bit for bit.

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> o_pos: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> o_keys: array<u32>;
@group(0) @binding(3) var<storage, read_write> o_values: array<u32>;

// The key of the keys pass, of the positions as they are (no condition applied, no clamp
// written).
@compute @workgroup_size(64)
fn keys_of_positions(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = linear_id(gid, p.row_threads);
    if i >= p.count {
        return;
    }
    o_keys[i] = node_index(stencil(o_pos[i].xyz, p.origin, p.inv_dx, p.n).base, p.n);
    o_values[i] = i;
}

@group(0) @binding(1) var<storage, read> g_order: array<u32>;
@group(0) @binding(2) var<storage, read> g_src: array<vec4<u32>>;
@group(0) @binding(3) var<storage, read_write> g_dst: array<vec4<u32>>;

// One 16-byte array in the sorted order: g_dst[i] = g_src[g_order[i]].
@compute @workgroup_size(64)
fn gather_rows(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = linear_id(gid, p.row_threads);
    if i >= p.count {
        return;
    }
    g_dst[i] = g_src[g_order[i]];
}
