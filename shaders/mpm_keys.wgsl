// MPM substep, first pass, per particle: the particle conditions on (v, C), the clamp into the
// safe region, and the key of the particle's stencil base cell for the sort by cell.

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

@compute @workgroup_size(64)
fn keys_of_cells(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = linear_id(gid, p.row_threads);
    if i >= p.count {
        return;
    }
    let time = bitcast<f32>(frame[FRAME_TIMES + frame[FRAME_SUBSTEP]]);
    let q = pos[i];
    let u = vel[i];
    var v = u.xyz;
    var c = columns(c0[i], c1[i], c2[i]);
    for (var k = 0u; k < p.particle_boundaries; k++) {
        apply_particle(boundaries[k], q.xyz, q.w, &v, &c, time, p.dt);
    }
    let x = clamp_safe(q.xyz, p.safe_lo, p.safe_hi);
    if any(bitcast<vec3<u32>>(x) != bitcast<vec3<u32>>(q.xyz)) {
        atomicAdd(&stats[STAT_CLAMPED], 1u);
    }
    pos[i] = vec4<f32>(x, q.w);
    vel[i] = vec4<f32>(v, u.w);
    c0[i] = vec4<f32>(c[0], 0.0);
    c1[i] = vec4<f32>(c[1], 0.0);
    c2[i] = vec4<f32>(c[2], 0.0);
    let s = stencil(x, p.origin, p.dx);
    let base = clamp(s.base, vec3<i32>(0), vec3<i32>(p.n) - vec3<i32>(3));
    keys[i] = (u32(base.x) * p.n.y + u32(base.y)) * p.n.z + u32(base.z);
    values[i] = i;
}
