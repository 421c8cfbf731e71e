//! Exclusive prefix sum of u32 on the GPU: the offsets a renderer needs to turn per-item counts
//! (tiles a Gaussian touches, say) into where each item writes, without a trip to the host.
//!
//! One workgroup can only scan what it holds, so the scan is multi-level: every level scans
//! blocks of [`BLOCK`] values and writes each block's total, the next level scans those totals,
//! and once a single block remains the walk goes back down adding each block's offset. The
//! number of values is known on the host, so the levels, their scratch buffers and their 2D
//! dispatch grids are all sized here; everything is recorded into the caller's encoder, and the
//! scratch buffers live as long as the recorded commands hold them (wgpu keeps them alive).

use super::context::{Gpu, GpuError, grid_2d};

const SOURCE: &str = include_str!("../../shaders/scan.wgsl");

/// Values one workgroup scans (256 threads of 4), as in the shader.
pub const BLOCK: u32 = 1024;

/// The per-level parameters, as the shader's `Level`.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Level {
    n: u32,
    blocks: u32,
    _pad: [u32; 2],
}

/// The prefix-sum kernels, compiled once.
#[derive(Debug)]
pub struct PrefixSum {
    scan_blocks: wgpu::ComputePipeline,
    add_offsets: wgpu::ComputePipeline,
    /// Workgroups per dispatch dimension; more blocks than this go to a 2D grid.
    max_workgroups: u32,
}

/// One level of the scan: `output = exclusive_scan(input)` block by block, block totals to
/// `totals` (the caller's `total` at the top level, where there is one block).
struct Pass {
    input: wgpu::Buffer,
    output: wgpu::Buffer,
    totals: wgpu::Buffer,
    level: Level,
}

impl PrefixSum {
    /// The kernels, dispatching up to the adapter's workgroups per dimension.
    pub fn new(gpu: &Gpu) -> Self {
        Self::with_max_workgroups(gpu, gpu.limits().max_compute_workgroups_per_dimension)
    }

    /// The kernels with a lower per-dimension dispatch limit, so tests reach the 2D grid with
    /// small inputs. `max_workgroups` is clamped to 1 ..= the adapter's limit.
    pub fn with_max_workgroups(gpu: &Gpu, max_workgroups: u32) -> Self {
        let limit = gpu.limits().max_compute_workgroups_per_dimension;
        Self {
            scan_blocks: gpu.pipeline("scan_blocks", SOURCE, "scan_blocks"),
            add_offsets: gpu.pipeline("add_block_offsets", SOURCE, "add_block_offsets"),
            max_workgroups: max_workgroups.clamp(1, limit.max(1)),
        }
    }

    /// Records into `encoder`: `output[i] = input[0] + … + input[i-1]` for `i < n` (wrapping
    /// modulo 2^32) and the sum of all `n` values in `total[0]`. `output[n..]` is untouched; for
    /// `n = 0` only `total` is written (0). `input` and `output` must be different buffers.
    pub fn encode(
        &self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        input: &wgpu::Buffer,
        output: &wgpu::Buffer,
        total: &wgpu::Buffer,
        n: u32,
    ) -> Result<(), GpuError> {
        let bytes = u64::from(n) * 4;
        for (what, buffer, needed) in
            [("input", input, bytes), ("output", output, bytes), ("total", total, 4)]
        {
            if buffer.size() < needed {
                return Err(GpuError::Validation(format!(
                    "prefix sum of {n} values: the {what} buffer holds {} bytes, {needed} needed",
                    buffer.size()
                )));
            }
        }
        let (blocks, max) = (n.div_ceil(BLOCK), self.max_workgroups);
        if u64::from(blocks) > u64::from(max) * u64::from(max) {
            return Err(GpuError::Validation(format!(
                "prefix sum of {n} values: {blocks} workgroups do not fit a {max} x {max} grid"
            )));
        }
        let passes = self.plan(gpu, input, output, total, n)?;
        let bind_groups: Vec<_> = passes
            .iter()
            .map(|p| {
                let level = gpu.uniform("scan level", bytemuck::bytes_of(&p.level));
                let scan = gpu.bind(&self.scan_blocks, &[&p.input, &p.output, &p.totals, &level]);
                (scan, level)
            })
            .collect();

        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("scan"),
            ..Default::default()
        });
        pass.set_pipeline(&self.scan_blocks);
        for (p, (scan, _)) in passes.iter().zip(&bind_groups) {
            let (x, y) = grid_2d(p.level.blocks, 1, self.max_workgroups);
            pass.set_bind_group(0, scan, &[]);
            pass.dispatch_workgroups(x, y, 1);
        }
        // Back down: level l's values get the scanned totals of their blocks, which level l+1
        // left in its output.
        pass.set_pipeline(&self.add_offsets);
        for l in (0..passes.len().saturating_sub(1)).rev() {
            let (p, upper) = (&passes[l], &passes[l + 1]);
            let level = &bind_groups[l].1;
            let add = gpu.bind(&self.add_offsets, &[&p.output, &upper.output, level]);
            let (x, y) = grid_2d(p.level.blocks, 1, self.max_workgroups);
            pass.set_bind_group(0, &add, &[]);
            pass.dispatch_workgroups(x, y, 1);
        }
        Ok(())
    }

    /// The levels for `n` values, from the caller's buffers up to the single top block.
    fn plan(
        &self,
        gpu: &Gpu,
        input: &wgpu::Buffer,
        output: &wgpu::Buffer,
        total: &wgpu::Buffer,
        n: u32,
    ) -> Result<Vec<Pass>, GpuError> {
        let mut passes = Vec::new();
        let (mut input, mut output, mut n) = (input.clone(), output.clone(), n);
        loop {
            let blocks = n.div_ceil(BLOCK).max(1);
            let level = Level { n, blocks, _pad: [0; 2] };
            if blocks == 1 {
                passes.push(Pass { input, output, totals: total.clone(), level });
                return Ok(passes);
            }
            let totals = gpu.storage("scan block totals", u64::from(blocks) * 4)?;
            let scanned = gpu.storage("scan block offsets", u64::from(blocks) * 4)?;
            passes.push(Pass { input, output, totals: totals.clone(), level });
            (input, output, n) = (totals, scanned, blocks);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::{SplitMix, test_gpu};

    fn cpu_scan(values: &[u32]) -> (Vec<u32>, u32) {
        let mut sum = 0u32;
        let out = values
            .iter()
            .map(|&v| {
                let before = sum;
                sum = sum.wrapping_add(v);
                before
            })
            .collect();
        (out, sum)
    }

    /// Scans `values` on the GPU; returns the output (and `extra` values past it, which must be
    /// untouched) and the total.
    fn gpu_scan(gpu: &Gpu, scan: &PrefixSum, values: &[u32], extra: usize) -> (Vec<u32>, u32) {
        let n = values.len();
        let input = gpu.upload("input", bytemuck::cast_slice(values)).unwrap();
        let sentinel = vec![0xDEAD_BEEF_u32; n + extra];
        let output = gpu.upload("output", bytemuck::cast_slice(&sentinel)).unwrap();
        let total = gpu.upload("total", bytemuck::bytes_of(&0xDEAD_BEEF_u32)).unwrap();
        let mut encoder = gpu.encoder();
        scan.encode(gpu, &mut encoder, &input, &output, &total, n as u32).unwrap();
        gpu.submit(encoder).unwrap();
        (gpu.read_u32(&output, n + extra).unwrap(), gpu.read_u32(&total, 1).unwrap()[0])
    }

    fn check(gpu: &Gpu, scan: &PrefixSum, values: &[u32]) {
        let n = values.len();
        let (expected, expected_total) = cpu_scan(values);
        let (got, total) = gpu_scan(gpu, scan, values, 3);
        assert_eq!(total, expected_total, "total of {n}");
        let first_wrong = (0..n).find(|&i| got[i] != expected[i]);
        assert_eq!(first_wrong, None, "scan of {n}: first wrong index");
        assert_eq!(&got[n..], &[0xDEAD_BEEF; 3], "values past {n} were written");
    }

    fn random(rng: &mut SplitMix, n: usize, below: u32) -> Vec<u32> {
        (0..n).map(|_| rng.next_u32() % below).collect()
    }

    #[test]
    fn matches_the_cpu_scan() {
        let gpu = test_gpu();
        let scan = PrefixSum::new(&gpu);
        let mut rng = SplitMix(1);
        for n in [0, 1, 255, 256, 257, 1000, 1023, 1024, 1025, 65536 + 13] {
            check(&gpu, &scan, &random(&mut rng, n, 1000));
        }
        // Full-range values: the sums wrap, as u32 addition does.
        check(&gpu, &scan, &random(&mut rng, 5000, u32::MAX));
    }

    #[test]
    fn blocks_beyond_the_dispatch_limit_use_a_2d_grid() {
        let gpu = test_gpu();
        // The real limit, 65535, would take 64M values to reach. At 8 workgroups a dimension,
        // 61 blocks run as 8 x 8 with 3 surplus workgroups; at 40, 1025 blocks take three
        // levels, the first as 40 x 26.
        let mut rng = SplitMix(2);
        for (max, n) in [(8, 61 * BLOCK - 1000), (40, 1024 * BLOCK + 5)] {
            let scan = PrefixSum::with_max_workgroups(&gpu, max);
            check(&gpu, &scan, &random(&mut rng, n as usize, 1000));
        }
        // More blocks than a 2D grid holds is an error, not a partial scan.
        let scan = PrefixSum::with_max_workgroups(&gpu, 2);
        let buffer = gpu.storage("big", 5 * u64::from(BLOCK) * 4).unwrap();
        let total = gpu.storage("total", 4).unwrap();
        let out = gpu.storage("out", 5 * u64::from(BLOCK) * 4).unwrap();
        let err = scan.encode(&gpu, &mut gpu.encoder(), &buffer, &out, &total, 5 * BLOCK);
        assert!(err.unwrap_err().to_string().contains("2 x 2"));
    }

    #[test]
    fn rejects_buffers_too_small() {
        let gpu = test_gpu();
        let scan = PrefixSum::new(&gpu);
        let small = gpu.storage("small", 16).unwrap();
        let mut encoder = gpu.encoder();
        let err = scan.encode(&gpu, &mut encoder, &small, &small, &small, 5).unwrap_err();
        assert!(err.to_string().contains("input buffer holds 16 bytes"), "{err}");
    }
}
