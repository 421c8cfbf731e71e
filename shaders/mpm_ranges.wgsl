// After the sort by cell: cell k's particles are [start, end) of the sorted list, found where
// the key changes (`cells[2k]`, `cells[2k + 1]`; cells without particles keep the zeros they
// were cleared to).

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> keys: array<u32>;
@group(0) @binding(2) var<storage, read_write> cells: array<u32>;

@compute @workgroup_size(64)
fn ranges_of_cells(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = linear_id(gid, p.row_threads);
    if q >= p.count {
        return;
    }
    let key = keys[q];
    if q == 0u || keys[q - 1u] != key {
        cells[2u * key] = q;
    }
    if q + 1u == p.count || keys[q + 1u] != key {
        cells[2u * key + 1u] = q + 1u;
    }
}
