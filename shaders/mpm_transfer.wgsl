// Per particle in cell order: the return mapping, the Kirchhoff stress, and what P2G gathers
// (material::project_and_stress, then the MLS-MPM affine term of solver::step_reference).

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> materials: array<Material>;
@group(0) @binding(2) var<storage, read> values: array<u32>;
@group(0) @binding(3) var<storage, read_write> particles: array<Particle>;
@group(0) @binding(4) var<storage, read_write> transfer: array<Transfer>;

@compute @workgroup_size(64)
fn transfer_of_particles(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = linear_id(gid, p.row_threads);
    if q >= p.count {
        return;
    }
    let i = values[q];
    let part = particles[i];
    let mat = materials[part.material];
    let r = project_and_stress(mat, part.f, part.yield_stress, part.log_jp, p.dt);
    particles[i].f = r.f;
    particles[i].yield_stress = r.yield_stress;
    particles[i].log_jp = r.log_jp;
    let m = part.mass;
    let affine = m * rpic(part.c, p.rpic)
        - (p.dt * part.volume0 * 4.0 * p.inv_dx * p.inv_dx) * r.tau;
    let s = stencil(part.x, p.origin, p.dx);
    transfer[q] = Transfer(vec4<f32>(s.fx, m), vec4<f32>(m * part.v, 0.0), affine);
}
