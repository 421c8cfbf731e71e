//! Rendering and scoring one operator of a dataset: every row's Gaussians from every test camera,
//! PSNR and SSIM against the ground truth (`train::metrics`, 3DGS conventions), images composited
//! on the split's background.

use super::lattice::Lattice;
use super::rows::{LatticeAtGaussians, Row};
use crate::render::renderer::BackendError;
use crate::render::{InputKeys, Renderer, SceneSplats, ScreenFilter, SplatInput};
use crate::scene::GaussianScene;
use crate::train::dataset::Dataset;
use crate::train::metrics::Evaluation;
pub use crate::train::metrics::score_views;

/// One row's scores on an operator, and its render of the strip's view.
#[derive(Debug, Clone, PartialEq)]
pub struct RowOutcome {
    pub row: Row,
    pub evaluation: Evaluation,
    /// The render of view `strip_view` (empty when the split has no such view).
    pub strip_render: Vec<f32>,
}

/// What [`score_operator`] reports after each view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OperatorProgress<'a> {
    pub row: Row,
    /// Views scored so far over all rows of this operator.
    pub done: usize,
    /// The view just scored (its index in the split) and its render (RGB, row-major).
    pub view: usize,
    pub rendered: &'a [f32],
}

/// Which rows to score and what to keep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoreOptions<'a> {
    pub rows: &'a [Row],
    /// Lattice steps of [`Row::OursIncremental`].
    pub incremental_steps: u32,
    /// The view whose renders go into the strip.
    pub strip_view: usize,
    /// The screen-space filter the scene was trained with.
    pub filter: ScreenFilter,
}

/// Scores the rows of `scene` deformed by `lattice` (the undeformed scene when `None`, as for
/// `rest`) on `dataset`, keeping each row's render of the strip's view.
///
/// The scene's covariances are its world covariances; the rows deform them from there.
pub fn score_operator(
    renderer: &mut dyn Renderer,
    scene: &GaussianScene,
    lattice: Option<&Lattice>,
    dataset: &Dataset,
    options: &ScoreOptions,
    progress: &mut dyn FnMut(OperatorProgress<'_>),
) -> Result<Vec<RowOutcome>, BackendError> {
    let ScoreOptions { rows, incremental_steps, strip_view, filter } = *options;
    let splats = SceneSplats::new(scene);
    let rest = splats.input();
    let at = lattice.map(|l| LatticeAtGaussians::new(l, &scene.positions));
    let covariances = scene.covariances();
    let mut outcomes = Vec::with_capacity(rows.len());
    let mut done = 0;
    for &row in rows {
        let deformed = at.as_ref().map(|at| at.deform(row, &covariances, incremental_steps));
        let input = match &deformed {
            Some(d) => SplatInput {
                positions: &d.positions,
                covariances: &d.covariances,
                view_rotations: d.view_rotations.as_deref(),
                // The rest scene's appearance, this row's geometry.
                keys: InputKeys { geometry: None, ..rest.keys },
                ..rest
            },
            None => rest,
        };
        let mut strip_render = Vec::new();
        let evaluation = score_views(renderer, &input, dataset, filter, |i, rendered, _| {
            if i == strip_view {
                strip_render = rendered.to_vec();
            }
            done += 1;
            progress(OperatorProgress { row, done, view: i, rendered });
        })?;
        outcomes.push(RowOutcome { row, evaluation, strip_render });
    }
    Ok(outcomes)
}
