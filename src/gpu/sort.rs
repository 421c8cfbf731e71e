//! Stable radix sort of (key, value) u32 pairs on the GPU, for the renderer's depth-and-tile
//! ordering of Gaussians, where the number of pairs is produced on the GPU and never read back.
//!
//! Reading the count back would stall the queue once a frame, so the sort is built around not
//! knowing it: every kernel is dispatched over a fixed number of workgroups derived from the
//! host-known capacity, and each reads `count[0]` itself to find its share (see the shader's
//! header for the passes). The cost is a few idle workgroups when the count is well under the
//! capacity; no indirect dispatch is needed, which keeps the kernels in core WebGPU.
//!
//! Least-significant-digit first with 4-bit digits: ceil(bits / 4) passes, each stable, so the
//! result is ordered by `key & mask(bits)` with ties in input order. Passes ping-pong between
//! the caller's buffers and [`SortScratch`]; after an odd number the pairs are copied back, so
//! the caller always finds them where they were.

use super::context::{Gpu, GpuError};

const SOURCE: &str = include_str!("../../shaders/radix_sort.wgsl");

/// Threads a workgroup, as the shader's `THREADS`.
const THREADS: u32 = 256;
/// The shader's lines that set the pairs a thread ranks in a tile and the tile's pairs, which
/// [`RadixSort::with_pairs_per_thread`] rewrites.
const PER_THREAD_LINE: &str = "const PER_THREAD: u32 = 16u;";
const TILE_LINE: &str = "const TILE: u32 = 4096u; // THREADS * PER_THREAD";
/// The environment variable that sets the pairs a thread ranks in a tile: 4, 8 or 16 (the
/// default). Every setting gives the same order (the sort is stable); which is fastest depends
/// on the adapter: more pairs a thread means fewer tiles, so fewer barriers a pair, and fewer
/// workgroups for a GPU to spread a pass over.
pub const SORT_PAIRS_ENV: &str = "PHYSSPLAT_SORT_PAIRS";
/// The settings [`SORT_PAIRS_ENV`] takes; the largest is the default.
const PAIRS_PER_THREAD: [u32; 3] = [4, 8, 16];
/// Bits a pass sorts by.
const RADIX_BITS: u32 = 4;
const DIGITS: u32 = 1 << RADIX_BITS;
/// The most workgroups a pass dispatches: their 16 counters each are scanned by one workgroup
/// (64 a thread at this limit), and past ~1024 chunks a GPU is full anyway.
const MAX_GROUPS: u32 = 1024;

/// One pass's parameters, as the shader's `Pass`.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Pass {
    shift: u32,
    mask: u32,
    groups: u32,
    capacity: u32,
}

/// The sort's kernels, compiled once.
#[derive(Debug)]
pub struct RadixSort {
    /// Pairs a workgroup ranks at a time: 256 threads, [`SORT_PAIRS_ENV`] pairs each.
    tile: u32,
    histogram: wgpu::ComputePipeline,
    scan_counts: wgpu::ComputePipeline,
    scatter: wgpu::ComputePipeline,
    copy_back: wgpu::ComputePipeline,
}

/// Buffers for sorting up to `capacity` pairs: the ping-pong halves and the digit counters.
#[derive(Debug)]
pub struct SortScratch {
    capacity: u32,
    /// Workgroups every pass dispatches.
    groups: u32,
    keys: wgpu::Buffer,
    values: wgpu::Buffer,
    /// 16 counters per workgroup, digit-major.
    hist: wgpu::Buffer,
}

impl SortScratch {
    /// The most pairs a sort with this scratch handles; a larger count is clamped to it.
    pub fn capacity(&self) -> u32 {
        self.capacity
    }
}

/// Workgroups for `capacity` pairs in tiles of `tile`: one per tile up to [`MAX_GROUPS`], at
/// least one.
fn groups_for(capacity: u32, tile: u32) -> u32 {
    capacity.div_ceil(tile).clamp(1, MAX_GROUPS)
}

/// The pairs a thread ranks in a tile, as [`SORT_PAIRS_ENV`] sets them.
pub fn sort_pairs_per_thread() -> u32 {
    pairs_per_thread(std::env::var(SORT_PAIRS_ENV).ok().as_deref())
}

/// The pairs a thread ranks for a [`SORT_PAIRS_ENV`] of `setting`: one of
/// [`PAIRS_PER_THREAD`], else (with a warning for anything else) the largest.
fn pairs_per_thread(setting: Option<&str>) -> u32 {
    let default = PAIRS_PER_THREAD[PAIRS_PER_THREAD.len() - 1];
    let Some(text) = setting else { return default };
    match text.trim().parse::<u32>() {
        Ok(n) if PAIRS_PER_THREAD.contains(&n) => n,
        _ => {
            tracing::warn!("{SORT_PAIRS_ENV}={text:?} is not 4, 8 or 16; using {default}");
            default
        }
    }
}

/// The passes for the lowest `bits` bits (at most 32): (shift, mask) of each digit.
fn digits(bits: u32) -> Vec<(u32, u32)> {
    let bits = bits.min(32);
    (0..bits.div_ceil(RADIX_BITS))
        .map(|p| {
            let shift = p * RADIX_BITS;
            let width = (bits - shift).min(RADIX_BITS);
            (shift, (1 << width) - 1)
        })
        .collect()
}

impl RadixSort {
    /// The sort with the tiles [`SORT_PAIRS_ENV`] asks for.
    pub fn new(gpu: &Gpu) -> Self {
        Self::with_pairs_per_thread(gpu, sort_pairs_per_thread())
    }

    /// The sort with tiles of 256 threads × `per_thread` pairs (4, 8 or 16).
    pub fn with_pairs_per_thread(gpu: &Gpu, per_thread: u32) -> Self {
        assert!(PAIRS_PER_THREAD.contains(&per_thread), "{per_thread} pairs a thread");
        let tile = THREADS * per_thread;
        let source = SOURCE
            .replace(PER_THREAD_LINE, &format!("const PER_THREAD: u32 = {per_thread}u;"))
            .replace(TILE_LINE, &format!("const TILE: u32 = {tile}u;"));
        Self {
            tile,
            histogram: gpu.pipeline("radix histogram", &source, "histogram"),
            scan_counts: gpu.pipeline("radix scan_counts", &source, "scan_counts"),
            scatter: gpu.pipeline("radix scatter", &source, "scatter"),
            copy_back: gpu.pipeline("radix copy_back", &source, "copy_back"),
        }
    }

    /// Scratch for sorts of up to `capacity` pairs (fails when a buffer would exceed the
    /// adapter's binding limit).
    pub fn scratch(&self, gpu: &Gpu, capacity: u32) -> Result<SortScratch, GpuError> {
        let groups = groups_for(capacity, self.tile);
        let bytes = u64::from(capacity) * 4;
        Ok(SortScratch {
            capacity,
            groups,
            keys: gpu.storage("radix sort keys", bytes)?,
            values: gpu.storage("radix sort values", bytes)?,
            hist: gpu.storage("radix sort counters", u64::from(DIGITS * groups) * 4)?,
        })
    }

    /// Records the sort of the first `min(count[0], scratch.capacity())` pairs of `keys` and
    /// `values` by the lowest `bits` bits of the key (32 at most; 0 sorts nothing): ascending,
    /// pairs of equal `key & mask` in their original order. Pairs past the count are untouched.
    /// `count` is read on the GPU only, when the commands run. `keys` and `values` must hold
    /// `capacity` pairs each.
    #[expect(
        clippy::too_many_arguments,
        reason = "the buffers are the caller's, not ours to bundle"
    )]
    pub fn encode(
        &self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        keys: &wgpu::Buffer,
        values: &wgpu::Buffer,
        count: &wgpu::Buffer,
        bits: u32,
        scratch: &SortScratch,
    ) -> Result<(), GpuError> {
        let capacity = scratch.capacity;
        let bytes = u64::from(capacity) * 4;
        for (what, buffer, needed) in
            [("keys", keys, bytes), ("values", values, bytes), ("count", count, 4)]
        {
            if buffer.size() < needed {
                return Err(GpuError::Validation(format!(
                    "radix sort of up to {capacity} pairs: the {what} buffer holds {} bytes, \
                     {needed} needed",
                    buffer.size()
                )));
            }
        }
        let digits = digits(bits);
        if digits.is_empty() || capacity == 0 {
            return Ok(());
        }
        let groups = scratch.groups;
        let ours = (&scratch.keys, &scratch.values);
        let theirs = (keys, values);

        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("radix sort"),
            ..Default::default()
        });
        for (p, &(shift, mask)) in digits.iter().enumerate() {
            // A uniform buffer per pass: they are all read when the pass runs, so one buffer
            // rewritten between dispatches would hold the last pass's digit for all of them.
            let params = Pass { shift, mask, groups, capacity };
            let params = gpu.uniform("radix sort pass", bytemuck::bytes_of(&params));
            let ((src_keys, src_values), (dst_keys, dst_values)) =
                if p % 2 == 0 { (theirs, ours) } else { (ours, theirs) };

            let bind = gpu.bind(&self.histogram, &[count, &params, src_keys, &scratch.hist]);
            pass.set_pipeline(&self.histogram);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(groups, 1, 1);

            let bind = gpu.bind(&self.scan_counts, &[&params, &scratch.hist]);
            pass.set_pipeline(&self.scan_counts);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(1, 1, 1);

            let bind = gpu.bind(
                &self.scatter,
                &[count, &params, src_keys, src_values, &scratch.hist, dst_keys, dst_values],
            );
            pass.set_pipeline(&self.scatter);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(groups, 1, 1);
        }
        if digits.len() % 2 == 1 {
            let params = Pass { shift: 0, mask: 0, groups, capacity };
            let params = gpu.uniform("radix sort copy", bytemuck::bytes_of(&params));
            let bind = gpu.bind(
                &self.copy_back,
                &[count, &params, &scratch.keys, &scratch.values, keys, values],
            );
            pass.set_pipeline(&self.copy_back);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(groups, 1, 1);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::{PrefixSum, SplitMix, test_gpu};

    const SENTINEL: u32 = 0xDEAD_BEEF;

    /// The CPU reference: the first `n` pairs stably sorted by `key & mask`, the rest as given.
    fn cpu_sort(keys: &[u32], values: &[u32], n: usize, bits: u32) -> (Vec<u32>, Vec<u32>) {
        let mask = if bits >= 32 { u32::MAX } else { (1 << bits) - 1 };
        let mut pairs: Vec<(u32, u32)> =
            keys[..n].iter().copied().zip(values[..n].to_vec()).collect();
        pairs.sort_by_key(|&(k, _)| k & mask); // stable
        let (mut k, mut v): (Vec<u32>, Vec<u32>) = pairs.into_iter().unzip();
        k.extend_from_slice(&keys[n..]);
        v.extend_from_slice(&values[n..]);
        (k, v)
    }

    /// Sorts on the GPU with `count` in a GPU buffer and scratch for `capacity` pairs; returns
    /// the whole key and value buffers.
    fn gpu_sort(
        gpu: &Gpu,
        sort: &RadixSort,
        keys: &[u32],
        values: &[u32],
        count: u32,
        capacity: u32,
        bits: u32,
    ) -> (Vec<u32>, Vec<u32>) {
        let key_buffer = gpu.upload("keys", bytemuck::cast_slice(keys)).unwrap();
        let value_buffer = gpu.upload("values", bytemuck::cast_slice(values)).unwrap();
        let count_buffer = gpu.upload("count", bytemuck::bytes_of(&count)).unwrap();
        let scratch = sort.scratch(gpu, capacity).unwrap();
        let mut encoder = gpu.encoder();
        sort.encode(gpu, &mut encoder, &key_buffer, &value_buffer, &count_buffer, bits, &scratch)
            .unwrap();
        gpu.submit(encoder).unwrap();
        (
            gpu.read_u32(&key_buffer, keys.len()).unwrap(),
            gpu.read_u32(&value_buffer, keys.len()).unwrap(),
        )
    }

    fn assert_same(what: &str, got: &[u32], expected: &[u32]) {
        assert_eq!(got.len(), expected.len(), "{what}: length");
        if let Some(i) = (0..got.len()).find(|&i| got[i] != expected[i]) {
            panic!("{what}: first difference at {i}: {} != {} (expected)", got[i], expected[i]);
        }
    }

    /// Sorts `keys` (values: their indices) by `bits` with `count` pairs on the GPU and scratch
    /// for `capacity`, against the CPU.
    fn check(gpu: &Gpu, sort: &RadixSort, keys: &[u32], count: u32, capacity: u32, bits: u32) {
        let values: Vec<u32> = (0..keys.len() as u32).collect();
        let n = count.min(capacity) as usize;
        let (expected_keys, expected_values) = cpu_sort(keys, &values, n, bits);
        let (got_keys, got_values) = gpu_sort(gpu, sort, keys, &values, count, capacity, bits);
        let what = format!("{} keys, count {count}, capacity {capacity}, {bits} bits", keys.len());
        assert_same(&format!("{what}: keys"), &got_keys, &expected_keys);
        assert_same(&format!("{what}: values"), &got_values, &expected_values);
    }

    fn random_keys(rng: &mut SplitMix, n: usize, modulus: Option<u32>) -> Vec<u32> {
        (0..n).map(|_| rng.next_u32()).map(|k| modulus.map_or(k, |m| k % m)).collect()
    }

    #[test]
    fn sorts_like_a_stable_cpu_sort() {
        let gpu = test_gpu();
        for per_thread in PAIRS_PER_THREAD {
            sorts_like_a_stable_cpu_sort_with(
                &gpu,
                &RadixSort::with_pairs_per_thread(&gpu, per_thread),
            );
        }
    }

    fn sorts_like_a_stable_cpu_sort_with(gpu: &Gpu, sort: &RadixSort) {
        let mut rng = SplitMix(3);
        for n in [0, 1, 100, 256, 257, 1000, 4096 + 7, 3 * sort.tile + 5] {
            for bits in [32, 13] {
                // Distinct-ish keys, then many duplicates: values (indices) show stability.
                for modulus in [None, Some(7)] {
                    let keys = random_keys(&mut rng, n as usize, modulus);
                    check(gpu, sort, &keys, n, n, bits);
                }
            }
        }
        // Odd and even pass counts (copied back or not), last passes narrower than 4 bits.
        for bits in [1, 4, 5, 9, 12, 31] {
            let keys = random_keys(&mut rng, 3000, None);
            check(gpu, sort, &keys, 3000, 3000, bits);
        }
    }

    #[test]
    fn the_tile_shape_is_set_by_rewriting_two_lines_of_the_shader() {
        assert!(SOURCE.contains(PER_THREAD_LINE) && SOURCE.contains(TILE_LINE));
        assert_eq!(SOURCE.matches("const PER_THREAD").count(), 1);
        assert_eq!(SOURCE.matches("const TILE").count(), 1);
        let cases =
            [(None, 16), (Some("8"), 8), (Some(" 4 "), 4), (Some("32"), 16), (Some("x"), 16)];
        for (setting, want) in cases {
            assert_eq!(pairs_per_thread(setting), want, "{setting:?}");
        }
    }

    #[test]
    fn sorts_many_pairs() {
        let gpu = test_gpu();
        let mut rng = SplitMix(4);
        // 25 workgroups of one tile each, then 1024 of two tiles or one (and a ragged end).
        let keys = random_keys(&mut rng, 100_000, None);
        check(&gpu, &RadixSort::new(&gpu), &keys, 100_000, 100_000, 32);
        for per_thread in PAIRS_PER_THREAD {
            let sort = RadixSort::with_pairs_per_thread(&gpu, per_thread);
            let n = sort.tile * MAX_GROUPS + 100_001;
            let keys = random_keys(&mut rng, n as usize, Some(1 << 12));
            check(&gpu, &sort, &keys, n, n, 13);
        }
    }

    #[test]
    fn sorts_only_the_count_and_clamps_it_to_the_capacity() {
        let gpu = test_gpu();
        let sort = RadixSort::new(&gpu);
        let mut rng = SplitMix(5);
        let keys = random_keys(&mut rng, 5000, Some(7));
        // Pairs past the count keep their places (with 9 bits, three passes, the result is
        // copied back from scratch, which must not carry anything past the count with it).
        for bits in [32, 13, 9] {
            for count in [0, 1, 300, 4321] {
                check(&gpu, &sort, &keys, count, 5000, bits);
            }
            // A count over the capacity sorts the capacity; buffers longer than it keep the rest.
            check(&gpu, &sort, &keys, 1_000_000, 4000, bits);
            check(&gpu, &sort, &keys, u32::MAX, 4000, bits);
        }
        // Nothing to sort by.
        check(&gpu, &sort, &keys, 5000, 5000, 0);
    }

    #[test]
    fn sorts_by_a_count_an_earlier_kernel_wrote() {
        // The renderer's shape: a scan's total is the count, in the same submission.
        let gpu = test_gpu();
        let scan = PrefixSum::new(&gpu);
        let sort = RadixSort::new(&gpu);
        let mut rng = SplitMix(6);
        let capacity = 2000;
        let flags: Vec<u32> = (0..capacity).map(|_| rng.next_u32() % 2).collect();
        let n = flags.iter().sum::<u32>();
        let keys = random_keys(&mut rng, capacity as usize, Some(100));
        let values: Vec<u32> = (0..capacity).collect();

        let flag_buffer = gpu.upload("flags", bytemuck::cast_slice(&flags)).unwrap();
        let offsets = gpu.storage("offsets", u64::from(capacity) * 4).unwrap();
        let count = gpu.upload("count", bytemuck::bytes_of(&SENTINEL)).unwrap();
        let key_buffer = gpu.upload("keys", bytemuck::cast_slice(&keys)).unwrap();
        let value_buffer = gpu.upload("values", bytemuck::cast_slice(&values)).unwrap();
        let scratch = sort.scratch(&gpu, capacity).unwrap();
        let mut encoder = gpu.encoder();
        scan.encode(&gpu, &mut encoder, &flag_buffer, &offsets, &count, capacity).unwrap();
        sort.encode(&gpu, &mut encoder, &key_buffer, &value_buffer, &count, 32, &scratch).unwrap();
        gpu.submit(encoder).unwrap();

        let (expected_keys, expected_values) = cpu_sort(&keys, &values, n as usize, 32);
        assert_same("keys", &gpu.read_u32(&key_buffer, keys.len()).unwrap(), &expected_keys);
        assert_same("values", &gpu.read_u32(&value_buffer, keys.len()).unwrap(), &expected_values);
    }

    #[test]
    fn rejects_buffers_under_the_capacity() {
        let gpu = test_gpu();
        let sort = RadixSort::new(&gpu);
        let scratch = sort.scratch(&gpu, 100).unwrap();
        let small = gpu.storage("small", 40).unwrap();
        let big = gpu.storage("big", 400).unwrap();
        let err = sort.encode(&gpu, &mut gpu.encoder(), &big, &small, &big, 32, &scratch);
        assert!(err.unwrap_err().to_string().contains("values buffer holds 40 bytes"));
    }

    #[test]
    fn digit_plan() {
        assert_eq!(digits(0), vec![]);
        assert_eq!(digits(4), vec![(0, 0xF)]);
        assert_eq!(digits(13), vec![(0, 0xF), (4, 0xF), (8, 0xF), (12, 0x1)]);
        assert_eq!(digits(32).len(), 8);
        assert_eq!(digits(99).len(), 8);
        let tile = 4096;
        let groups = (groups_for(0, tile), groups_for(tile + 1, tile), groups_for(u32::MAX, tile));
        assert_eq!(groups, (1, 2, MAX_GROUPS));
    }
}
