// P2G as a gather, then the grid update, per node: the node sums the contributions of the
// particles whose stencil reaches it (those based in the 27 cells at node − (0..2)³), in nine
// rows of three cells along z, each row one run of the sorted list (its cells are consecutive
// keys), so the sum has one fixed order and the result is the same bit for bit every run. Then
// momentum to velocity, gravity, damping and the grid conditions (fast::grid_update).

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> frame: array<u32>;
@group(0) @binding(2) var<storage, read> boundaries: array<Boundary>;
@group(0) @binding(3) var<storage, read> cells: array<u32>;
@group(0) @binding(4) var<storage, read> t0: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read> t1: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read> t2: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read> t3: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read_write> grid: array<vec4<f32>>;
// The nodes the particles reach (mpm_box.wgsl), which this pass is dispatched over: a node
// outside them is neither written nor read this substep.
@group(0) @binding(9) var<storage, read> node_box: array<u32>;

const NO_CELL: u32 = 0xffffffffu;

@compute @workgroup_size(64)
fn update_nodes(@builtin(global_invocation_id) gid: vec3<u32>) {
    let k = linear_id(gid, node_box[3]);
    if k >= node_box[7] {
        return;
    }
    let n = p.n;
    let size = vec3<u32>(node_box[4], node_box[5], node_box[6]);
    let local = vec3<u32>(k / (size.y * size.z), (k / size.z) % size.y, k % size.z);
    let node = vec3<u32>(node_box[0], node_box[1], node_box[2]) + local;
    let idx = node_index(node, n);
    var momentum = vec3<f32>(0.0);
    var mass = 0.0;
    for (var a = 0u; a < 3u; a++) {
        if node.x < a || node.x - a + 3u > n.x {
            continue;
        }
        for (var b = 0u; b < 3u; b++) {
            if node.y < b || node.y - b + 3u > n.y {
                continue;
            }
            // The cells z − 2, z − 1, z of this row (c = 2, 1, 0) that exist: consecutive, so
            // their particles are one run of the sorted list; a particle's c follows from the
            // cell starts (NO_CELL for an empty or missing cell, which holds no particle).
            let row = ((node.x - a) * n.y + (node.y - b)) * n.z + node.z;
            var starts = vec3<u32>(NO_CELL);
            var first = NO_CELL;
            var last = 0u;
            for (var c = 0u; c < 3u; c++) {
                if node.z < c || node.z - c + 3u > n.z {
                    continue;
                }
                let s = cells[2u * (row - c)];
                let e = cells[2u * (row - c) + 1u];
                if e > s {
                    starts[c] = s;
                    first = min(first, s);
                    last = max(last, e);
                }
            }
            for (var q = first; q < last; q++) {
                let c = select(select(2u, 1u, q >= starts.y), 0u, q >= starts.x);
                let offset = vec3<u32>(a, b, c);
                let fx_mass = t0[q];
                let m1 = t1[q];
                let fx = fx_mass.xyz;
                let w = bspline_at(fx, offset);
                let weight = w.x * w.y * w.z;
                let dpos = (vec3<f32>(offset) - fx) * p.dx;
                momentum += weight * (m1.xyz + affine_of(m1, t2[q], t3[q]) * dpos);
                mass += weight * fx_mass.w;
            }
        }
    }
    if mass <= 0.0 {
        grid[idx] = vec4<f32>(0.0);
        return;
    }
    let time = bitcast<f32>(frame[FRAME_TIMES + frame[FRAME_SUBSTEP]]);
    // Corrected: velocities off by a driver's biased division would carry every particle along.
    var v = divided(momentum, mass) + p.dt * p.gravity;
    v *= p.damping;
    let x = p.origin + p.dx * vec3<f32>(node);
    for (var k = 0u; k < p.grid_boundaries; k++) {
        v = apply_grid(boundaries[k], n, node, x, p.dx, time, v);
    }
    grid[idx] = vec4<f32>(v, mass);
}
