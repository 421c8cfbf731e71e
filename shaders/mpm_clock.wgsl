// The end of a substep: the next substep's index in the frame (its time is in `frame` too).

@group(0) @binding(0) var<storage, read_write> frame: array<u32>;

@compute @workgroup_size(1)
fn next_substep() {
    frame[FRAME_SUBSTEP] += 1u;
}
