// Per particle in cell order: the return mapping, the Kirchhoff stress, and what P2G gathers
// (material::project_and_stress, then the MLS-MPM affine term of solver::step_reference).

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> materials: array<Material>;
@group(0) @binding(2) var<storage, read> values: array<u32>;
@group(0) @binding(3) var<storage, read> pos: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> vel: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read> cmat: array<mat3x3<f32>>;
@group(0) @binding(6) var<storage, read_write> fmat: array<mat3x3<f32>>;
@group(0) @binding(7) var<storage, read_write> aux: array<vec4<u32>>;
@group(0) @binding(8) var<storage, read_write> transfer: array<Transfer>;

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
    let r = project_and_stress(mat, fmat[i], bitcast<f32>(a.x), bitcast<f32>(a.y), p.dt);
    fmat[i] = r.f;
    aux[i] = vec4<u32>(bitcast<u32>(r.yield_stress), bitcast<u32>(r.log_jp), a.z, a.w);
    let m = x.w;
    let affine = m * rpic(cmat[i], p.rpic) - (p.dt * u.w * 4.0 * p.inv_dx * p.inv_dx) * r.tau;
    let s = stencil(x.xyz, p.origin, p.dx);
    transfer[q] = Transfer(vec4<f32>(s.fx, m), vec4<f32>(m * u.xyz, 0.0), affine);
}
