// The blended image in 8 bits a channel, one thread a pixel, packed r | g << 8 | b << 16 |
// a << 24 (the host's RGBA byte order). The level is the host's (image::to_u8: clamp, ·255,
// +½, truncate), settled by comparisons with the least value of each level (`thresholds`,
// image::u8_thresholds): `v · 255 + 0.5` alone may be contracted into one fused multiply–add
// here, which rounds once where the host rounds twice. (For · 255 that moves no f32 in [0, 1]
// by a level, as every level's least value shows; the thresholds do not rest on that.)

struct Params {
    pixels: u32,
    row_threads: u32,
    _pad: vec2<u32>,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> thresholds: array<f32, 256>;
@group(0) @binding(2) var<storage, read> image: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> packed: array<u32>;

fn level(v: f32) -> u32 {
    if !(v > 0.0) {
        return 0u;
    }
    if v >= 1.0 {
        return 255u;
    }
    // Within one level of the host's; the thresholds decide.
    var k = min(u32(v * 255.0 + 0.5), 255u);
    if k > 0u && v < thresholds[k] {
        k -= 1u;
    } else if k < 255u && v >= thresholds[k + 1u] {
        k += 1u;
    }
    return k;
}

@compute @workgroup_size(256)
fn pack(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.y * p.row_threads + gid.x;
    if i >= p.pixels {
        return;
    }
    let c = image[i];
    packed[i] = level(c.x) | (level(c.y) << 8u) | (level(c.z) << 16u) | (level(c.w) << 24u);
}
