// A frame's deformed Gaussians, by particle id, in the host's layout (DeformedGaussians::fill):
// the position, the covariance F A⁰ Fᵀ (or the incremental state's) as six numbers, and the
// harmonics' rotation polar(F) = U Vᵀ (or the incremental R) as nine, by columns. Only these
// cross to the host each frame, not the particle state.

struct DeformParams {
    count: u32,
    gaussians: u32,
    incremental: u32,
    row_threads: u32,
}

@group(0) @binding(0) var<uniform> d: DeformParams;
@group(0) @binding(1) var<storage, read> pos: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> fmat: array<mat3x3<f32>>;
@group(0) @binding(3) var<storage, read> aux: array<vec4<u32>>;
@group(0) @binding(4) var<storage, read> rest: array<f32>;
@group(0) @binding(5) var<storage, read> kin: array<Kin>;
@group(0) @binding(6) var<storage, read_write> out_positions: array<f32>;
@group(0) @binding(7) var<storage, read_write> out_covariances: array<f32>;
@group(0) @binding(8) var<storage, read_write> out_rotations: array<f32>;

fn symmetric(xx: f32, xy: f32, xz: f32, yy: f32, yz: f32, zz: f32) -> mat3x3<f32> {
    return mat3x3<f32>(vec3<f32>(xx, xy, xz), vec3<f32>(xy, yy, yz), vec3<f32>(xz, yz, zz));
}

@compute @workgroup_size(64)
fn deform_gaussians(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = linear_id(gid, d.row_threads);
    if i >= d.count {
        return;
    }
    let id = aux[i].w;
    if id >= d.gaussians {
        return;
    }
    var a: mat3x3<f32>;
    var r: mat3x3<f32>;
    if d.incremental == 1u {
        let k = kin[id];
        a = symmetric(k.a0.x, k.a0.y, k.a0.z, k.a0.w, k.a1.x, k.a1.y);
        r = k.r;
    } else {
        let f = fmat[i];
        let b = id * 6u;
        let a0 = symmetric(rest[b], rest[b + 1u], rest[b + 2u], rest[b + 3u], rest[b + 4u], rest[b + 5u]);
        a = f * a0 * transpose(f);
        let svd = svd3(f);
        r = svd.u * transpose(svd.v);
    }
    let x = pos[i].xyz;
    out_positions[id * 3u] = x.x;
    out_positions[id * 3u + 1u] = x.y;
    out_positions[id * 3u + 2u] = x.z;
    let c = id * 6u;
    out_covariances[c] = a[0].x;
    out_covariances[c + 1u] = a[1].x;
    out_covariances[c + 2u] = a[2].x;
    out_covariances[c + 3u] = a[1].y;
    out_covariances[c + 4u] = a[2].y;
    out_covariances[c + 5u] = a[2].z;
    let o = id * 9u;
    for (var col = 0u; col < 3u; col++) {
        out_rotations[o + col * 3u] = r[col].x;
        out_rotations[o + col * 3u + 1u] = r[col].y;
        out_rotations[o + col * 3u + 2u] = r[col].z;
    }
}
