//! The GPU rasteriser against the CPU reference on the same inputs.

use glam::{Mat3, Vec3};

use super::*;
use crate::gpu::hardware_rounding::with_hardware_rounding;
use crate::gpu::{test_gpu, test_gpu_with_binding_limit};
use crate::render::rasterize::rasterize_with_stats;
use crate::render::rasterize::tests::{Scene, camera, random_camera, random_scene};
use crate::render::{DILATION, SceneSplats, ScreenFilter};
use crate::scene::Covariance;
use crate::scene::procedural::{Builtin, generate};

fn max_diff(got: &Image, want: &Image) -> f32 {
    got.rgba.iter().zip(&want.rgba).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max)
}

/// Whether `gpu` rounds as the CPU does. lavapipe, CI's adapter, does: its counts equal the
/// CPU's and its pixels lie within a few f32 roundings of them. Vulkan lets other adapters
/// divide and take square roots and exponentials a few ulp from the correctly rounded result,
/// and fuse a multiply with an add; a value within such an error of a threshold then goes the
/// other way (a splat's α at 1/255 or at the transmittance cut-off, its 3σ radius at a whole
/// pixel), which moves a tile list by a splat and the pixels that splat reaches by up to its
/// α·T·c there (1/255 for α, exp(-4.5) ≈ 0.011 of its opacity for a radius).
fn rounds_as_the_cpu(gpu: &Gpu) -> bool {
    gpu.report.name.contains("llvmpipe")
}

/// Checks a GPU image against the CPU's: no channel of any pixel off by more than `bound`
/// where the adapter rounds as the CPU does; elsewhere PSNR ≥ 50 dB and all but 1% of the
/// channels within `bound`, since the few pixels a threshold sent the other way may differ by
/// a splat's α·T·c (see [`rounds_as_the_cpu`]).
fn assert_near_cpu(gpu: &Gpu, got: &Image, want: &Image, bound: f32) {
    assert_eq!((got.width, got.height), (want.width, want.height));
    let (p, d) = (crate::train::metrics::psnr(&got.rgba, &want.rgba), max_diff(got, want));
    let off = got.rgba.iter().zip(&want.rgba).filter(|(a, b)| (*a - *b).abs() > bound).count();
    println!("PSNR {p:.1} dB, largest difference {d:e}, {off} channels over {bound:e}");
    if rounds_as_the_cpu(gpu) {
        assert!(p >= 50.0 && d <= bound, "PSNR {p:.1} dB, largest difference {d:e}");
    } else {
        let allowed = got.rgba.len() / 100;
        assert!(p >= 50.0 && off <= allowed, "PSNR {p:.1} dB, {off} channels over {bound:e}");
    }
}

/// Checks a GPU render's counts against the CPU's: equal where the adapter rounds as the CPU
/// does; elsewhere the same inputs and non-finite ones, and visible splats and tile pairs
/// within 0.1% (and a few) of the CPU's, for the splats a threshold sent the other way.
fn assert_counts_near_cpu(gpu: &Gpu, got: &RenderStats, want: &RenderStats) {
    if rounds_as_the_cpu(gpu) {
        assert_eq!(got, want, "counts differ");
        return;
    }
    let near = |a: usize, b: usize, slack: usize| a.abs_diff(b) <= b / 1000 + slack;
    assert!(
        got.gaussians == want.gaussians
            && got.non_finite == want.non_finite
            && near(got.visible, want.visible, 2)
            && near(got.tile_gaussian_pairs, want.tile_gaussian_pairs, 16),
        "counts differ: {got:?} against the CPU's {want:?}"
    );
}

/// Renders `scene` on both backends and checks the images and counts agree: PSNR ≥ 50 dB and
/// no channel of any pixel off by more than `bound`, a few times f32 rounding of a blended sum
/// (on an adapter that rounds as the CPU does, else as [`assert_near_cpu`] says).
fn compare(
    renderer: &mut GpuRenderer,
    scene: &Scene,
    camera: &Camera,
    options: &RenderOptions,
    bound: f32,
) {
    let (want, want_stats) = rasterize_with_stats(&scene.input(), camera, options);
    let (got, got_stats) = renderer.render(&scene.input(), camera, options).expect("GPU render");
    assert_counts_near_cpu(&renderer.gpu, &got_stats, &want_stats);
    assert_near_cpu(&renderer.gpu, &got, &want, bound);
}

fn renderer() -> GpuRenderer {
    GpuRenderer::new(test_gpu())
}

#[test]
fn one_gaussian() {
    let mut s = Scene::with_degree(0);
    s.push(Vec3::new(0.1, -0.05, 3.0), 0.01, 0.8, [0.9, 0.4, 0.1]);
    let cam = camera(64, 48, 60.0, 32.0, 24.0);
    compare(&mut renderer(), &s, &cam, &RenderOptions::default(), 1e-5);
}

#[test]
fn many_overlapping_with_sh_and_view_rotations() {
    let s = random_scene(3000, 7);
    let options = RenderOptions { background: Vec3::new(0.2, 0.3, 0.4), ..Default::default() };
    compare(&mut renderer(), &s, &random_camera(), &options, 1e-3);
}

#[test]
fn sizes_that_are_not_multiples_of_the_tile() {
    let s = random_scene(500, 11);
    let mut r = renderer();
    for (w, h) in [(1, 1), (17, 5), (37, 23), (200, 15)] {
        let cam = Camera::look_at(Vec3::new(0.0, 0.0, -4.0), Vec3::ZERO, Vec3::Y, 50.0, w, h);
        compare(&mut r, &s, &cam, &RenderOptions::default(), 1e-3);
    }
}

#[test]
fn behind_the_camera_huge_tiny_and_non_finite() {
    let mut s = Scene::with_degree(0);
    s.push(Vec3::new(0.0, 0.0, -2.0), 0.05, 0.9, [1.0, 0.0, 0.0]); // behind
    s.push(Vec3::new(0.0, 0.0, 0.1), 0.05, 0.9, [1.0, 0.0, 0.0]); // nearer than the near plane
    s.push(Vec3::new(0.0, 0.0, 3.0), 40.0, 0.5, [0.0, 1.0, 0.0]); // covers the whole image
    s.push(Vec3::new(0.2, 0.1, 2.0), 1e-9, 0.9, [0.0, 0.0, 1.0]); // far below a pixel
    s.push(Vec3::new(0.1, 0.1, 2.0), 0.01, 0.001, [1.0, 1.0, 1.0]); // below 1/255 opacity
    s.push(Vec3::new(f32::NAN, 0.0, 2.0), 0.01, 0.9, [1.0, 1.0, 1.0]);
    s.push(Vec3::new(0.0, 0.0, 2.0), f32::INFINITY, 0.9, [1.0, 1.0, 1.0]);
    s.push(Vec3::new(-0.3, 0.2, 2.5), 0.02, f32::NAN, [1.0, 1.0, 1.0]);
    s.push(Vec3::new(-0.2, -0.2, 2.5), 0.02, 0.7, [0.3, 0.6, 0.9]);
    let cam = camera(70, 50, 60.0, 35.0, 25.0);
    compare(&mut renderer(), &s, &cam, &RenderOptions::default(), 1e-4);
}

#[test]
fn splats_over_hundreds_of_tiles_each() {
    // 24 faint Gaussians each over the whole of a 320×240 image (300 tiles), so nearly all the
    // frame's entries come from splats the projection's coarse count takes in, and that count
    // is checked against the scan's total (`entry_total`).
    let mut s = Scene::with_degree(0);
    for k in 0..24 {
        let t = k as f32 / 24.0;
        s.push(
            Vec3::new(0.3 * t - 0.15, 0.1 - 0.2 * t, 3.0 + t),
            20.0,
            0.1,
            [f64::from(t), 0.5, 1.0 - f64::from(t)],
        );
    }
    let cam = camera(320, 240, 60.0, 160.0, 120.0);
    let mut r = renderer();
    compare(&mut r, &s, &cam, &RenderOptions::default(), 1e-4);
    let (_, stats) = r.render(&s.input(), &cam, &RenderOptions::default()).unwrap();
    assert!(stats.tile_gaussian_pairs > 24 * 256, "{stats:?}");
}

#[test]
fn more_gaussians_than_one_dispatch_row_and_a_growing_entry_list() {
    let s = random_scene(2000, 5);
    // 2000 Gaussians need 8 workgroups of 256; at most 3 a dimension makes the grid 2D.
    let mut r = renderer().with_max_groups(3);
    r.capacity = 1;
    compare(&mut r, &s, &random_camera(), &RenderOptions::default(), 1e-3);
    assert!(r.capacity > 1, "the entry list grew");
    // The second frame fits the grown list.
    compare(&mut r, &s, &random_camera(), &RenderOptions::default(), 1e-3);
}

#[test]
fn empty_input_and_lowered_sh_degree() {
    let empty = Scene::with_degree(3);
    let options = RenderOptions { background: Vec3::new(0.5, 0.25, 1.0), ..Default::default() };
    compare(&mut renderer(), &empty, &random_camera(), &options, 0.0);
    let s = random_scene(400, 3);
    let options = RenderOptions { max_sh_degree: Some(1), ..Default::default() };
    compare(&mut renderer(), &s, &random_camera(), &options, 1e-3);
}

#[test]
fn equal_depths_keep_input_order() {
    // Two opaque Gaussians at the same depth: the first in input order is in front, as on the CPU.
    let mut s = Scene::with_degree(0);
    s.push_sh(Vec3::new(0.0, 0.0, 2.0), Covariance::isotropic(0.2), 0.99, &[3.0, -1.0, -1.0]);
    s.push_sh(Vec3::new(0.0, 0.0, 2.0), Covariance::isotropic(0.2), 0.99, &[-1.0, 3.0, -1.0]);
    s.view_rotations = Some(vec![Mat3::IDENTITY; 2]);
    let cam = camera(32, 32, 40.0, 16.0, 16.0);
    compare(&mut renderer(), &s, &cam, &RenderOptions::default(), 1e-5);
}

#[test]
fn inputs_larger_than_one_binding_are_projected_in_chunks() {
    // 6000 Gaussians of SH degree 3 hold 1.15 MB of coefficients: over a 512 KiB binding limit,
    // they are projected in three chunks, with the same bits as in one.
    let s = random_scene(6000, 13);
    let limit = 512 << 10;
    assert!(s.input().sh.len() as u64 * 4 > limit);
    let cam = random_camera();
    let options = RenderOptions::default();
    let (whole, whole_stats) = renderer().render(&s.input(), &cam, &options).expect("one chunk");
    let mut split = GpuRenderer::new(test_gpu_with_binding_limit(limit));
    let (chunked, chunked_stats) = split.render(&s.input(), &cam, &options).expect("chunks");
    assert_eq!(chunked_stats, whole_stats);
    assert!(chunked.rgba == whole.rgba, "largest difference {:e}", max_diff(&chunked, &whole));
    compare(&mut split, &s, &cam, &options, 1e-3);
}

#[test]
fn a_scene_in_one_binding_after_one_in_chunks_binds_no_more_than_it_holds() {
    // The renderer keeps its input buffers between frames: after 6000 Gaussians in chunks they
    // are larger than one binding, and 1000 that fit one must bind only their own bytes.
    let limit = 512 << 10;
    let mut r = GpuRenderer::new(test_gpu_with_binding_limit(limit));
    let (cam, options) = (random_camera(), RenderOptions::default());
    r.render(&random_scene(6000, 13).input(), &cam, &options).expect("chunks");
    let small = random_scene(1000, 14);
    assert!(small.input().sh.len() as u64 * 4 < limit);
    let (after, after_stats) = r.render(&small.input(), &cam, &options).expect("one binding");
    let (fresh, fresh_stats) = renderer().render(&small.input(), &cam, &options).unwrap();
    assert_eq!(after_stats, fresh_stats);
    assert!(after.rgba == fresh.rgba, "largest difference {:e}", max_diff(&after, &fresh));
}

#[test]
fn an_entry_total_that_may_have_wrapped_is_refused() {
    assert_eq!(entry_total(1000, 10, 0), Ok(1000));
    assert_eq!(entry_total(4_000_000_000, 1000, 15_625_000), Ok(4_000_000_000));
    // 600 000 splats over 8160 tiles each (a whole 1080p image): 4.9e9 entries, which the
    // scan's u32 wraps to 6.7e8, within every limit.
    let (visible, tiles) = (600_000u64, 8160u64);
    let wrapped = (visible * tiles % (1 << 32)) as u32;
    let coarse = (visible * (tiles >> 8)) as u32;
    let bound = entry_total(wrapped, visible as u32, coarse).unwrap_err();
    assert!(bound >= visible * tiles, "{bound}");
}

#[test]
fn per_gaussian_outputs_over_the_binding_limit_are_a_clear_error() {
    // 16 bytes a Gaussian in the widest output: 5000 need 80 000 bytes, over a 64 KiB limit,
    // which holds 4096.
    let s = random_scene(5000, 2);
    let mut r = GpuRenderer::new(test_gpu_with_binding_limit(64 << 10));
    let e = r.render(&s.input(), &random_camera(), &RenderOptions::default()).unwrap_err();
    let message = e.to_string();
    assert!(message.contains("splats") && message.contains("limit"), "{message}");
    assert!(message.contains("at most 4096 Gaussians"), "{message}");
}

#[test]
fn per_gaussian_outputs_of_16_bytes_each_fit_where_a_48_byte_splat_would_not() {
    // 3000 Gaussians: 48 000 bytes in each splat array, under a 64 KiB limit that one array of
    // 48-byte splats (144 000 bytes) would exceed; the same bits as without the limit.
    let s = random_scene(3000, 2);
    // random_camera's view at 60×40 px, so that the image fits the limit too.
    let cam = Camera::look_at(Vec3::new(0.4, -0.3, -4.0), Vec3::ZERO, Vec3::Y, 55.0, 60, 40);
    let options = RenderOptions::default();
    let (whole, whole_stats) = renderer().render(&s.input(), &cam, &options).expect("unlimited");
    let mut small = GpuRenderer::new(test_gpu_with_binding_limit(64 << 10));
    let (split, split_stats) = small.render(&s.input(), &cam, &options).expect("limited");
    assert_eq!(split_stats, whole_stats);
    assert!(split_stats.visible > 1000, "{split_stats:?}");
    assert!(split.rgba == whole.rgba, "largest difference {:e}", max_diff(&split, &whole));
}

#[test]
fn the_widest_kernel_binds_as_many_storage_buffers_as_the_renderer_asks_of_an_adapter() {
    let kernels = [PROJECT, GATHER, EMIT, RANGES, BLEND, PACK];
    let widest = kernels.iter().map(|k| k.matches("var<storage").count()).max();
    assert_eq!(widest, Some(STORAGE_BUFFERS as usize));
    let mut r = GpuRenderer::new(test_gpu().with_storage_buffers_per_kernel(STORAGE_BUFFERS - 1));
    let s = random_scene(10, 1);
    let e = r.render(&s.input(), &random_camera(), &RenderOptions::default()).unwrap_err();
    assert!(e.to_string().contains("binds 13 storage buffers"), "{e}");
}

#[test]
fn projection_chunks_fit_the_limit_and_start_aligned() {
    assert_eq!(projection_chunk(1000, 192, 1 << 20, 256), Some(1000));
    // 65536 / 192 = 341 Gaussians fit; 64 a group keeps 256-byte offsets: 320.
    assert_eq!(projection_chunk(1000, 192, 65536, 256), Some(320));
    for stride in [4u64, 12, 24, 36, 48, 108, 192] {
        assert_eq!(320 * stride % 256, 0, "stride {stride}");
    }
    assert_eq!(projection_chunk(1000, 192, 1000, 256), None);
    assert_eq!(projection_chunk(10, 192, 1000, 4), Some(5));
}

#[test]
fn unchanged_inputs_stay_on_the_device_and_changed_ones_are_copied() {
    let scene = generate(Builtin::Ball, 2000, 3, 17);
    let splats = SceneSplats::new(&scene);
    let cam = random_camera();
    let options = RenderOptions::default();
    let mut r = renderer();
    let (first, _) = r.render(&splats.input(), &cam, &options).unwrap();
    let everything = r.last_upload_bytes().unwrap();
    assert!(everything >= 2000 * (12 + 24 + 4 + 192), "{everything} bytes");
    // The same scene again: nothing to copy but the Gaussian count, the same image.
    let (again, _) = r.render(&splats.input(), &cam, &options).unwrap();
    assert_eq!(r.last_upload_bytes().unwrap(), 4);
    assert!(again.rgba == first.rgba);
    // Moved centres under the scene's appearance key (as the lattice rows pass them): the new
    // positions are copied, the harmonics are not, and the image is the CPU's.
    let moved: Vec<Vec3> = scene.positions.iter().map(|p| *p + Vec3::new(0.2, 0.0, 0.0)).collect();
    let input = SplatInput { positions: &moved, ..splats.input() };
    let (got, _) = r.render(&input, &cam, &options).unwrap();
    assert_eq!(r.last_upload_bytes().unwrap(), 2000 * 12 + 4, "only the positions and the count");
    let (want, _) = rasterize_with_stats(&input, &cam, &options);
    assert_near_cpu(&r.gpu, &got, &want, 1e-3);
    // Another scene has other keys: all of it is copied.
    let other = generate(Builtin::Ball, 2000, 3, 18);
    let other_splats = SceneSplats::new(&other);
    let (got, _) = r.render(&other_splats.input(), &cam, &options).unwrap();
    assert_eq!(r.last_upload_bytes().unwrap(), everything);
    let (want, _) = rasterize_with_stats(&other_splats.input(), &cam, &options);
    assert_near_cpu(&r.gpu, &got, &want, 1e-3);
}

#[test]
fn antialiased_mode_matches_the_cpu() {
    let s = random_scene(3000, 9);
    for dilation in [DILATION, 0.043, 1.5] {
        for antialiased in [true, false] {
            let filter = ScreenFilter { dilation, antialiased };
            let options = RenderOptions { filter, ..Default::default() };
            compare(&mut renderer(), &s, &random_camera(), &options, 1e-3);
        }
    }
}

/// The render tests' standard for adapters that round otherwise than the CPU (see
/// [`rounds_as_the_cpu`]), met on lavapipe with the kernels given the error Vulkan allows a
/// hardware GPU's exp, log, sqrt and division, and their multiply-adds fused
/// (`with_hardware_rounding`).
#[test]
fn kernels_with_a_hardware_gpus_rounding_meet_the_standard_set_for_one() {
    let project = with_hardware_rounding(PROJECT);
    assert!(project.calls > 0 && project.divisions > 0 && project.contractions > 0);
    let blend = with_hardware_rounding(BLEND);
    assert!(blend.calls > 0 && blend.contractions > 0); // its one division is a constant's
    let mut gpu = test_gpu();
    // Judged as another adapter is, which these kernels make it.
    gpu.report.name = "lavapipe with a hardware GPU's rounding".into();
    let mut rounded = GpuRenderer::with_kernels_edited(gpu, |s| with_hardware_rounding(s).source);
    assert!(!rounds_as_the_cpu(&rounded.gpu));
    let options = RenderOptions::default();
    let scenes = [
        (random_scene(3000, 7), random_camera()),
        (random_scene(3000, 9), random_camera()),
        (random_scene(500, 11), Camera::look_at(Vec3::Z * -4.0, Vec3::ZERO, Vec3::Y, 50.0, 37, 23)),
    ];
    for (scene, cam) in &scenes {
        compare(&mut rounded, scene, cam, &options, 1e-3);
    }
    // The rewritten kernels compute something else: this is not the exact run again.
    let (scene, cam) = &scenes[0];
    let (a, _) = rounded.render(&scene.input(), cam, &options).unwrap();
    let (b, _) = renderer().render(&scene.input(), cam, &options).unwrap();
    assert!(a.rgba != b.rgba, "the rounding changed no pixel");
}

/// Runs the 8-bit conversion alone on `values` (four a pixel).
fn pack_on_the_device(r: &GpuRenderer, values: &[f32]) -> Vec<u8> {
    let gpu = &r.gpu;
    let pixels = (values.len() / 4) as u32;
    let image = gpu.upload("test image", bytemuck::cast_slice(values)).unwrap();
    let packed = gpu.storage("test packed", u64::from(pixels) * 4).unwrap();
    let (px, py) = grid_2d(pixels, GROUP, r.max_groups);
    let params = PackParams { pixels, row_threads: px * GROUP, _pad: [0; 2] };
    let params = gpu.uniform("pack params", bytemuck::bytes_of(&params));
    let bind = gpu.bind(&r.pack, &[&params, &r.thresholds, &image, &packed]);
    let mut encoder = gpu.encoder();
    dispatch(&mut encoder, &r.pack, &bind, (px, py, 1));
    gpu.submit_and_read(encoder, &[(&packed, u64::from(pixels) * 4)]).unwrap().remove(0)
}

#[test]
fn the_device_rounds_to_8_bits_as_the_host_does() {
    // Every level's least value and the floats beside it (where a rounding of v·255 + ½ other
    // than the host's would move a level), the ends, values outside [0, 1], and a spread.
    let mut values = vec![0.0f32, 1.0, -0.5, 2.0, f32::MIN_POSITIVE, 1e-30, 0.99999994];
    for t in crate::render::image::u8_thresholds().into_iter().skip(1) {
        values.extend([t, f32::from_bits(t.to_bits() - 1), f32::from_bits(t.to_bits() + 1)]);
    }
    values.extend((0..20_000).map(|i| i as f32 / 19_999.0));
    values.resize(values.len().next_multiple_of(4), 0.5);
    let want: Vec<u8> = values.iter().map(|&v| crate::render::image::to_u8(v)).collect();
    // lavapipe rounds v·255 + ½ twice, as the host does; the kernels rewritten with a hardware
    // GPU's rounding fuse it, as NVIDIA's compiler may. (Neither moves a level without the
    // thresholds either: no least value of a level is one where the two roundings part.)
    let fused = GpuRenderer::with_kernels_edited(test_gpu(), |s| with_hardware_rounding(s).source);
    assert!(with_hardware_rounding(PACK).contractions > 0, "nothing fused in the pack kernel");
    for (what, r) in [("lavapipe", renderer()), ("fused", fused)] {
        let got = pack_on_the_device(&r, &values);
        let wrong: Vec<_> = (0..values.len()).filter(|&i| got[i] != want[i]).collect();
        assert!(
            wrong.is_empty(),
            "{what}: {} values differ, first {:?}",
            wrong.len(),
            wrong.first().map(|&i| (values[i], got[i], want[i]))
        );
    }
}

#[test]
fn an_8_bit_render_is_the_f32_render_in_8_bits() {
    let mut r = renderer().with_max_groups(3);
    let options = RenderOptions { background: Vec3::new(0.2, 0.7, 0.4), ..Default::default() };
    for (scene, (w, h)) in [(random_scene(2000, 5), (53, 41)), (Scene::with_degree(0), (9, 7))] {
        let cam = Camera::look_at(Vec3::new(0.0, 0.0, -4.0), Vec3::ZERO, Vec3::Y, 50.0, w, h);
        let (float, a) = r.render(&scene.input(), &cam, &options).unwrap();
        let (byte, b) = r.render8(&scene.input(), &cam, &options).unwrap();
        assert_eq!(a, b);
        assert!(byte == float.to_image8(), "the 8-bit render differs at {w}×{h}");
    }
}

#[test]
fn a_profiled_frame_is_the_frame_with_the_time_of_each_stage() {
    let mut r = renderer();
    let scene = random_scene(3000, 9);
    let options = RenderOptions::default();
    let cam = Camera::look_at(Vec3::new(0.0, 0.0, -4.0), Vec3::ZERO, Vec3::Y, 50.0, 67, 45);
    let (want, want_stats) = r.render8(&scene.input(), &cam, &options).unwrap();
    let start = std::time::Instant::now();
    let (got, stats, times) = r.profile8(&scene.input(), &cam, &options).unwrap();
    let wall = start.elapsed().as_secs_f64();
    assert!(got == want, "profiling changed the frame");
    assert_eq!(stats, want_stats);
    let times = times.expect("lavapipe writes timestamps");
    let names: Vec<&str> = times.iter().map(|t| t.0).collect();
    assert_eq!(names, RENDER_STAGES);
    let total: f64 = times.iter().map(|t| t.1).sum();
    println!("{times:?}: {total} s of {wall} s");
    for name in ["project", "depth sort", "tile sort", "blend"] {
        assert!(times.iter().any(|&(n, s)| n == name && s > 0.0), "{name}: {times:?}");
    }
    assert!(total <= wall, "{total} s of device time in {wall} s");
    // The next frame is stamped no more, and an empty one has nothing to time.
    assert!(r.render8(&scene.input(), &cam, &options).unwrap().0 == want);
    let (_, _, none) = r.profile8(&Scene::with_degree(0).input(), &cam, &options).unwrap();
    assert!(none.is_none());
}

/// The timestamps a frame writes (its start, its image done, the image copied out) add up to
/// the device's time, change no pixel, and leave profiled frames out.
#[test]
fn frames_report_their_device_time_and_the_same_images_as_frames_without_timestamps() {
    let scene = random_scene(3000, 9);
    let cam = Camera::look_at(Vec3::new(0.0, 0.0, -4.0), Vec3::ZERO, Vec3::Y, 50.0, 67, 45);
    let options = RenderOptions::default();
    let mut plain = renderer();
    plain.frame_stamps = None;
    let mut timed = renderer();
    assert_eq!(plain.device_seconds(), None);
    let start = std::time::Instant::now();
    let first = timed.render8(&scene.input(), &cam, &options).unwrap().0;
    let second = timed.render(&scene.input(), &cam, &options).unwrap().0;
    let wall = start.elapsed().as_secs_f64();
    assert!(first == plain.render8(&scene.input(), &cam, &options).unwrap().0);
    assert!(second == plain.render(&scene.input(), &cam, &options).unwrap().0);
    let d = timed.device_seconds().expect("lavapipe writes timestamps");
    println!("{d:?} in {wall} s");
    assert_eq!(d.frames, 2);
    assert!(d.compute > d.copy_out && d.copy_out >= 0.0, "{d:?}");
    assert!(d.compute + d.copy_out <= wall, "{d:?} in {wall} s");
    timed.profile8(&scene.input(), &cam, &options).unwrap();
    assert_eq!(timed.device_seconds(), Some(d), "a profiled frame was counted");
}
