// Before the grid pass: the nodes it must visit, the box of base cells in use (`reach`, from
// mpm_keys.wgsl) grown by the stencil's two nodes, as the grid pass's indirect dispatch and the
// box its threads map to. Nodes outside it have no mass and G2P never reads them.

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> reach: array<u32>;
// Workgroups (x, y, z) of the grid pass.
@group(0) @binding(2) var<storage, read_write> dispatch: array<u32>;
// The box: first node x, y, z; threads a dispatch row; size x, y, z; nodes.
@group(0) @binding(3) var<storage, read_write> node_box: array<u32>;

@compute @workgroup_size(1)
fn size_grid_pass() {
    let lo = ~vec3<u32>(reach[0], reach[1], reach[2]);
    let hi = min(vec3<u32>(reach[3], reach[4], reach[5]) + vec3<u32>(2u), p.n - vec3<u32>(1u));
    var size = vec3<u32>(0u);
    if p.count > 0u && all(lo <= hi) {
        size = hi - lo + vec3<u32>(1u);
    }
    let nodes = size.x * size.y * size.z;
    // context::grid_2d, with the whole grid's row as the widest row.
    let groups = (nodes + 63u) / 64u;
    let widest = p.row_threads / 64u;
    var x = groups;
    var y = 1u;
    if groups > widest {
        y = (groups + widest - 1u) / widest;
        x = (groups + y - 1u) / y;
    }
    dispatch[0] = x;
    dispatch[1] = y;
    dispatch[2] = 1u;
    node_box[0] = lo.x;
    node_box[1] = lo.y;
    node_box[2] = lo.z;
    node_box[3] = x * 64u;
    node_box[4] = size.x;
    node_box[5] = size.y;
    node_box[6] = size.z;
    node_box[7] = nodes;
}
