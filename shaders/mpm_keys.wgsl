// MPM substep, first pass, per particle: the particle conditions on (v, C), the clamp into the
// safe region, the key of the particle's stencil base cell for the sort by cell, and the box of
// base cells in use (`reach`), so the grid pass skips the nodes no particle reaches.

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> frame: array<u32>;
@group(0) @binding(2) var<storage, read> boundaries: array<Boundary>;
@group(0) @binding(3) var<storage, read_write> pos: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> vel: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> c0: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read_write> c1: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> c2: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read_write> keys: array<u32>;
@group(0) @binding(9) var<storage, read_write> values: array<u32>;
@group(0) @binding(10) var<storage, read_write> stats: array<atomic<u32>>;
// The base cells' box as maxima (cleared each substep): bitwise-not of the least x, y, z, then
// the greatest x, y, z.
@group(0) @binding(11) var<storage, read_write> reach: array<atomic<u32>>;

// The workgroup's share of `reach` first, so one global atomic a workgroup meets on each word
// (global atomics on one address serialise). Workgroup memory starts zeroed.
var<workgroup> group_reach: array<atomic<u32>, 6>;

@compute @workgroup_size(64)
fn keys_of_cells(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let i = linear_id(gid, p.row_threads);
    if i < p.count {
        let base = key_particle(i);
        atomicMax(&group_reach[0], ~base.x);
        atomicMax(&group_reach[1], ~base.y);
        atomicMax(&group_reach[2], ~base.z);
        atomicMax(&group_reach[3], base.x);
        atomicMax(&group_reach[4], base.y);
        atomicMax(&group_reach[5], base.z);
    }
    workgroupBarrier();
    if lid < 6u {
        atomicMax(&reach[lid], atomicLoad(&group_reach[lid]));
    }
}

// Particle i's conditions, clamp and key; returns its base cell.
fn key_particle(i: u32) -> vec3<u32> {
    let q = pos[i];
    // Only the particle conditions read or change (v, C); without any (most scenes) this pass
    // reads 16 bytes a particle instead of 80 and writes the keys alone.
    if p.particle_boundaries > 0u {
        let time = bitcast<f32>(frame[FRAME_TIMES + frame[FRAME_SUBSTEP]]);
        let u = vel[i];
        var v = u.xyz;
        var c = columns(c0[i], c1[i], c2[i]);
        for (var k = 0u; k < p.particle_boundaries; k++) {
            apply_particle(boundaries[k], q.xyz, q.w, &v, &c, time, p.dt);
        }
        vel[i] = vec4<f32>(v, u.w);
        c0[i] = vec4<f32>(c[0], 0.0);
        c1[i] = vec4<f32>(c[1], 0.0);
        c2[i] = vec4<f32>(c[2], 0.0);
    }
    let x = clamp_safe(q.xyz, p.safe_lo, p.safe_hi);
    if !same_bits(x, q.xyz) {
        atomicAdd(&stats[STAT_CLAMPED], 1u);
        pos[i] = vec4<f32>(x, q.w);
    }
    let base = stencil(x, p.origin, p.inv_dx, p.n).base;
    keys[i] = node_index(base, p.n);
    values[i] = i;
    return base;
}
