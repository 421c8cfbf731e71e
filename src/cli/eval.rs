//! `physsplat eval`: a scene's PSNR and SSIM on the cameras of a dataset split.

use std::path::PathBuf;

use clap::Args;

use super::exit::{Exit, Failure, WithExit};
use crate::atomic_file;
use crate::render::Image;
use crate::scene::{load, repair};
use crate::train::dataset::{Background, DatasetError, load_split};
use crate::train::metrics::{Evaluation, evaluate_each};

/// Arguments of `physsplat eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The scene to score: a 3DGS `.ply` (or `.splat`).
    pub scene: PathBuf,
    /// A NeRF-synthetic / Blender dataset folder (holding transforms_<split>.json and the images).
    pub dataset: PathBuf,
    /// The split to render: its cameras and ground truth come from transforms_<split>.json.
    #[arg(long, default_value = "test_rest")]
    pub split: String,
    /// Background the ground truth is composited on and the scene rendered over.
    #[arg(long, value_enum, default_value_t = Background::Black)]
    pub background: Background,
    /// Print one JSON object (per-image scores and the means) instead of text lines; an infinite
    /// PSNR (a perfect match) is written as null.
    #[arg(long)]
    pub json: bool,
    /// Also write each render as DIR/<image name>.png (8-bit RGB).
    #[arg(long, value_name = "DIR")]
    pub save_images: Option<PathBuf>,
    /// The renderer. The CPU rasteriser by default: it is the reference scores are quoted
    /// against; the GPU one agrees with it to ~1e-5 per pixel and is faster on a real GPU.
    #[arg(long, value_enum, default_value_t = super::args::BackendArg::Cpu)]
    pub backend: super::args::BackendArg,
    /// Which usable GPU to render on (`physsplat devices` lists them).
    #[arg(long, value_name = "N")]
    pub device: Option<usize>,
    /// The screen-space filter the scene was trained with.
    #[command(flatten)]
    pub filter: super::args::FilterArgs,
}

pub fn eval(args: &EvalArgs) -> Result<(), Failure> {
    let mut scene = load::load_scene(&args.scene).exit(Exit::BadInput)?;
    let report = repair::drop_invalid(&mut scene);
    if !report.is_clean() {
        tracing::warn!("{}: {report}", args.scene.display());
    }
    if scene.is_empty() {
        return Err(Failure::input(anyhow::anyhow!(
            "{} has no usable Gaussians",
            args.scene.display()
        )));
    }
    let dataset = load_split(&args.dataset, &args.split, args.background).map_err(|e| {
        let flag = match e {
            DatasetError::NoTransforms { .. } => "; choose one with --split",
            _ => "",
        };
        Failure::input(anyhow::anyhow!("{e}{flag}"))
    })?;
    if let Some(dir) = &args.save_images {
        std::fs::create_dir_all(dir).map_err(|e| {
            Failure::transient(anyhow::anyhow!("cannot create `{}`: {e}", dir.display()))
        })?;
    }
    let mut renderer = crate::job::backend::renderer(args.backend.into(), args.device)?;
    let start = std::time::Instant::now();
    let mut write_error = None;
    let evaluation = evaluate_each(
        renderer.as_mut(),
        &scene,
        &dataset,
        args.filter.filter(),
        |view, rendered, score| {
            if !args.json {
                println!(
                    "{}  PSNR {}  SSIM {:.4}",
                    score.name,
                    format_psnr(score.psnr),
                    score.ssim
                );
            }
            if let (Some(dir), None) = (&args.save_images, &write_error) {
                let (width, height) = (view.camera.width, view.camera.height);
                let png = Image::from_rgb(rendered, width, height).encode_png(false);
                let path = dir.join(format!("{}.png", score.name));
                if let Err(e) = atomic_file::write(&path, &png) {
                    write_error = Some(anyhow::anyhow!("cannot write `{}`: {e}", path.display()));
                }
            }
        },
    )?;
    if let Some(e) = write_error {
        return Err(Failure::transient(e));
    }
    tracing::info!(
        "rendered and scored {} views of {} Gaussians in {:.2} s",
        evaluation.images.len(),
        scene.len(),
        start.elapsed().as_secs_f64()
    );
    if args.json {
        let text = serde_json::to_string_pretty(&evaluation)
            .map_err(|e| Failure::transient(anyhow::anyhow!("cannot write JSON: {e}")))?;
        println!("{text}");
    } else {
        println!("{}", summary_line(&evaluation));
    }
    Ok(())
}

/// `mean PSNR 31.20 SSIM 0.9712 over 100 images`.
pub fn summary_line(evaluation: &Evaluation) -> String {
    let n = evaluation.images.len();
    format!(
        "mean PSNR {} SSIM {:.4} over {n} image{}",
        format_psnr(evaluation.mean_psnr),
        evaluation.mean_ssim,
        if n == 1 { "" } else { "s" }
    )
}

fn format_psnr(psnr: f32) -> String {
    if psnr.is_finite() { format!("{psnr:.2}") } else { "inf".into() }
}
