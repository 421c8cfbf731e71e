// The incremental kinematics per particle (kinematics::advance_covariance / advance_rotation):
// a ← a + dt (C a + (C a)ᵀ), R ← polar((I + dt C) R), kept by particle id.

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> c0: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> c1: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> c2: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> aux: array<vec4<u32>>;
@group(0) @binding(5) var<storage, read_write> k0: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read_write> k1: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> k2: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read_write> k3: array<vec4<f32>>;

@compute @workgroup_size(64)
fn advance_kinematics(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = linear_id(gid, p.row_threads);
    if i >= p.count {
        return;
    }
    let id = aux[i].w;
    let c = columns(c0[i], c1[i], c2[i]);
    let r0 = k0[id];
    let r1 = k1[id];
    let r2 = k2[id];
    let a = kin_covariance(r0, r1, r2, k3[id]);
    let la = c * a;
    let m = a + p.dt * (la + transpose(la));
    let svd = svd3((identity3() + p.dt * c) * kin_rotation(r0, r1, r2));
    let r = svd.u * transpose(svd.v);
    k0[id] = vec4<f32>(r[0], m[0].x);
    k1[id] = vec4<f32>(r[1], m[1].x);
    k2[id] = vec4<f32>(r[2], m[2].x);
    k3[id] = vec4<f32>(m[1].y, m[2].y, m[2].z, 0.0);
}
