// Per particle in cell order: the return mapping, the Kirchhoff stress, and what P2G gathers
// (material::project_and_stress, then the MLS-MPM affine term of solver::step_reference).

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> materials: array<Material>;
@group(0) @binding(2) var<storage, read> values: array<u32>;
@group(0) @binding(3) var<storage, read> pos: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> vel: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read> c0: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read> c1: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read> c2: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read_write> f0: array<vec4<f32>>;
@group(0) @binding(9) var<storage, read_write> f1: array<vec4<f32>>;
@group(0) @binding(10) var<storage, read_write> f2: array<vec4<f32>>;
@group(0) @binding(11) var<storage, read_write> aux: array<vec4<u32>>;
@group(0) @binding(12) var<storage, read_write> t0: array<vec4<f32>>;
@group(0) @binding(13) var<storage, read_write> t1: array<vec4<f32>>;
@group(0) @binding(14) var<storage, read_write> t2: array<vec4<f32>>;
@group(0) @binding(15) var<storage, read_write> t3: array<vec4<f32>>;
// The sorted keys: particle q's base cell as the gather will take it.
@group(0) @binding(16) var<storage, read> keys: array<u32>;

@compute @workgroup_size(64)
fn transfer_of_particles(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = linear_id(gid, p.row_threads);
    if q >= p.count {
        return;
    }
    let i = values[q];
    let x = pos[i];
    let u = vel[i];
    let a = aux[i];
    let mat = materials[a.z];
    let f = columns(f0[i], f1[i], f2[i]);
    let r = project_and_stress(mat, f, bitcast<f32>(a.x), bitcast<f32>(a.y), p.dt);
    // Written back only when the return mapping changed them: elastic particles (and plastic
    // ones inside their yield surface) keep F and their state, and skip 64 bytes of writes.
    if !(same_bits(r.f[0], f[0]) && same_bits(r.f[1], f[1]) && same_bits(r.f[2], f[2])) {
        f0[i] = vec4<f32>(r.f[0], 0.0);
        f1[i] = vec4<f32>(r.f[1], 0.0);
        f2[i] = vec4<f32>(r.f[2], 0.0);
    }
    let state = vec2<u32>(bitcast<u32>(r.yield_stress), bitcast<u32>(r.log_jp));
    if any(state != a.xy) {
        aux[i] = vec4<u32>(state, a.z, a.w);
    }
    let m = x.w;
    let c = columns(c0[i], c1[i], c2[i]);
    let affine = m * rpic(c, p.rpic) - (p.dt * u.w * 4.0 * p.inv_dx * p.inv_dx) * r.tau;
    // The offset from the cell of the particle's key, not from a base computed again here: a
    // driver may round x/dx differently in two kernels (fusing the subtraction below into the
    // product, say), and weights measured from one base but applied at another would move the
    // particle's mass by a node.
    let fx = (x.xyz - p.origin) * p.inv_dx - vec3<f32>(cell_of_key(keys[q], p.n));
    let packed = pack_affine(affine, m * u.xyz);
    t0[q] = vec4<f32>(fx, m);
    t1[q] = packed[0];
    t2[q] = packed[1];
    t3[q] = packed[2];
}
