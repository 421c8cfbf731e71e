// The incremental kinematics per particle (kinematics::advance_covariance / advance_rotation):
// a ← a + dt (C a + (C a)ᵀ), R ← polar((I + dt C) R), kept by particle id.

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> cmat: array<mat3x3<f32>>;
@group(0) @binding(2) var<storage, read> aux: array<vec4<u32>>;
@group(0) @binding(3) var<storage, read_write> kin: array<Kin>;

@compute @workgroup_size(64)
fn advance_kinematics(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = linear_id(gid, p.row_threads);
    if i >= p.count {
        return;
    }
    let id = aux[i].w;
    let c = cmat[i];
    let k = kin[id];
    let a = mat3x3<f32>(
        vec3<f32>(k.a0.x, k.a0.y, k.a0.z),
        vec3<f32>(k.a0.y, k.a0.w, k.a1.x),
        vec3<f32>(k.a0.z, k.a1.x, k.a1.y),
    );
    let la = c * a;
    let m = a + p.dt * (la + transpose(la));
    let svd = svd3((identity3() + p.dt * c) * k.r);
    kin[id] = Kin(
        svd.u * transpose(svd.v),
        vec4<f32>(m[0].x, m[1].x, m[2].x, m[1].y),
        vec4<f32>(m[2].y, m[2].z, 0.0, 0.0),
    );
}
