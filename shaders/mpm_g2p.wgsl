// G2P per particle (fast::g2p_bin_body): velocity and its gradient C from the grid, F ←
// (I + dt C) F, advection, the clamp into the safe region without outward velocity, and the
// frame's checks (clamps, non-finite state, the largest speed, a particle past a cell a step).

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> frame: array<u32>;
@group(0) @binding(2) var<storage, read> grid: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> pos: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> velocities: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> c0: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read_write> c1: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> c2: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read_write> f0: array<vec4<f32>>;
@group(0) @binding(9) var<storage, read_write> f1: array<vec4<f32>>;
@group(0) @binding(10) var<storage, read_write> f2: array<vec4<f32>>;
@group(0) @binding(11) var<storage, read_write> stats: array<atomic<u32>>;

// The workgroup's largest speed (as bits: non-negative floats order as their bits), so one
// global atomic a workgroup, not one a particle, meets on the frame's single stats word; global
// atomics on one address serialise. Workgroup memory starts zeroed.
var<workgroup> fastest: atomic<u32>;

@compute @workgroup_size(64)
fn gather_particles(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let i = linear_id(gid, p.row_threads);
    if i < p.count {
        let speed = move_particle(i);
        atomicMax(&fastest, bitcast<u32>(speed));
    }
    workgroupBarrier();
    if lid == 0u {
        atomicMax(&stats[STAT_MAX_SPEED], atomicLoad(&fastest));
    }
}

// Particle i's G2P; returns its new speed (0 when its state is not finite).
fn move_particle(i: u32) -> f32 {
    let q = pos[i];
    let s = stencil(q.xyz, p.origin, p.inv_dx, p.n);
    let base = s.base;
    var w = bspline(s.fx);
    var vel = vec3<f32>(0.0);
    var b = mat3x3<f32>();
    for (var a = 0u; a < 3u; a++) {
        for (var bb = 0u; bb < 3u; bb++) {
            for (var c = 0u; c < 3u; c++) {
                let node = base + vec3<u32>(a, bb, c);
                let gv = grid[node_index(node, p.n)].xyz;
                let weight = w[a].x * w[bb].y * w[c].z;
                let d = vec3<f32>(f32(a), f32(bb), f32(c)) - s.fx;
                vel += weight * gv;
                b += mat3x3<f32>(gv * (weight * d.x), gv * (weight * d.y), gv * (weight * d.z));
            }
        }
    }
    let cm = b * (4.0 * p.inv_dx);
    let f = (identity3() + p.dt * cm) * columns(f0[i], f1[i], f2[i]);
    let xn = q.xyz + p.dt * vel;
    let x = clamp_safe(xn, p.safe_lo, p.safe_hi);
    let substep = frame[FRAME_SUBSTEP];
    if !same_bits(x, xn) {
        atomicAdd(&stats[STAT_CLAMPED], 1u);
        vel = select(vel, max(vel, vec3<f32>(0.0)), xn < p.safe_lo);
        vel = select(vel, min(vel, vec3<f32>(0.0)), xn > p.safe_hi);
    }
    pos[i] = vec4<f32>(x, q.w);
    velocities[i] = vec4<f32>(vel, velocities[i].w);
    c0[i] = vec4<f32>(cm[0], 0.0);
    c1[i] = vec4<f32>(cm[1], 0.0);
    c2[i] = vec4<f32>(cm[2], 0.0);
    f0[i] = vec4<f32>(f[0], 0.0);
    f1[i] = vec4<f32>(f[1], 0.0);
    f2[i] = vec4<f32>(f[2], 0.0);
    if !(finite3(vel) && finite_mat(cm) && finite_mat(f)) {
        atomicMin(&stats[STAT_FIRST_NON_FINITE], substep);
        if substep + 1u == frame[FRAME_SUBSTEPS] {
            atomicAdd(&stats[STAT_NON_FINITE], 1u);
        }
        return 0.0;
    }
    let speed = length(vel);
    if speed * p.dt > p.dx {
        atomicMin(&stats[STAT_FIRST_RUNAWAY], substep);
    }
    return speed;
}
