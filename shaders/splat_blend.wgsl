// Stage 3, 3DGS `renderCUDA`: one 16×16 workgroup per tile, one thread per pixel, the tile's
// list read front to back in batches of 256 splats through workgroup memory. Each pixel sees the
// same splats in the same order with the same arithmetic as the CPU's `blend_tile` (which only
// adds a conservative box test that skips pixels where α < 1/255 anyway).

struct Params {
    width: u32,
    height: u32,
    tiles_x: u32,
    _pad: u32,
    background: vec4<f32>,
}

struct Splat {
    a: vec4<f32>, // x, y, opacity, depth
    b: vec4<f32>, // conic a, b, c, power_min
    c: vec4<f32>, // r, g, b, 0
}

@group(0) @binding(0) var<uniform> p: Params;
// A splat's three parts in arrays of their own (splat_project.wgsl).
@group(0) @binding(1) var<storage, read> splat_a: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> splat_b: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> splat_c: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> entry_splats: array<u32>;
@group(0) @binding(5) var<storage, read> ranges: array<vec2<u32>>;
@group(0) @binding(6) var<storage, read_write> image: array<vec4<f32>>;

const ALPHA_MIN: f32 = 0.003921569; // 1 / 255
const ALPHA_MAX: f32 = 0.99;
const T_MIN: f32 = 0.0001;
const BATCH: u32 = 256u;

var<workgroup> batch: array<Splat, 256>;
var<workgroup> done_count: atomic<u32>;
var<workgroup> stop: u32;
var<workgroup> range: vec2<u32>;

@compute @workgroup_size(16, 16)
fn blend(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let tile = wid.y * p.tiles_x + wid.x;
    let px = wid.x * 16u + lid.x;
    let py = wid.y * 16u + lid.y;
    let inside = px < p.width && py < p.height;
    var done = !inside;
    if done {
        atomicAdd(&done_count, 1u);
    }
    if li == 0u {
        range = ranges[tile];
    }
    let r = workgroupUniformLoad(&range);
    let fpx = f32(px);
    let fpy = f32(py);
    var color = vec3<f32>(0.0);
    var trans = 1.0;
    for (var start = r.x; start < r.y; start += BATCH) {
        if li == 0u {
            stop = select(0u, 1u, atomicLoad(&done_count) == 256u);
        }
        if workgroupUniformLoad(&stop) == 1u {
            break;
        }
        let e = start + li;
        if e < r.y {
            let j = entry_splats[e];
            batch[li] = Splat(splat_a[j], splat_b[j], splat_c[j]);
        }
        workgroupBarrier();
        let in_batch = min(BATCH, r.y - start);
        for (var k = 0u; k < in_batch && !done; k++) {
            let g = batch[k];
            let dx = g.a.x - fpx;
            let dy = g.a.y - fpy;
            let power = -0.5 * (g.b.x * dx * dx + g.b.z * dy * dy) - g.b.y * dx * dy;
            if !(power <= 0.0 && power >= g.b.w) {
                continue;
            }
            let alpha = min(g.a.z * exp(power), ALPHA_MAX);
            if alpha < ALPHA_MIN {
                continue;
            }
            let test_t = trans * (1.0 - alpha);
            if test_t < T_MIN {
                done = true;
                atomicAdd(&done_count, 1u);
                continue;
            }
            color += g.c.xyz * alpha * trans;
            trans = test_t;
        }
        workgroupBarrier();
    }
    if inside {
        image[py * p.width + px] = vec4<f32>(color + trans * p.background.xyz, 1.0 - trans);
    }
}
