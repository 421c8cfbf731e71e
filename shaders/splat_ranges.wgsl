// 3DGS `identifyTileRanges`: after the sort by tile, tile t's entries are [start, end) of the
// list, found where the tile id changes. Tiles without entries keep the (0, 0) they were
// cleared to.

struct Params {
    row_threads: u32,
    capacity: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> total: array<u32>;
@group(0) @binding(2) var<storage, read> entry_tiles: array<u32>;
@group(0) @binding(3) var<storage, read_write> ranges: array<vec2<u32>>;

@compute @workgroup_size(256)
fn ranges_of_tiles(@builtin(global_invocation_id) gid: vec3<u32>) {
    let e = gid.y * p.row_threads + gid.x;
    let n = min(total[0], p.capacity);
    if e >= n {
        return;
    }
    let t = entry_tiles[e];
    if e == 0u || entry_tiles[e - 1u] != t {
        ranges[t].x = e;
    }
    if e + 1u == n || entry_tiles[e + 1u] != t {
        ranges[t].y = e + 1u;
    }
}
