//! The encode stage: `frames/` into `video.mp4`.

use super::error::JobError;
use super::inputs::JobInputs;
use super::output::OutputLayout;
use super::progress::Progress;
use crate::video::{self, EncodeSettings};

/// Encodes every frame; all must have been rendered.
pub fn encode_stage(
    inputs: &JobInputs,
    layout: &OutputLayout,
    progress: &mut dyn Progress,
) -> Result<(), JobError> {
    let frames = inputs.spec.output.frames;
    if let Some(missing) =
        (0..frames).find(|&f| !layout.frames_dir.join(video::frame_file_name(f)).exists())
    {
        return Err(JobError::FramesMissing { missing, frames, dir: layout.frames_dir.clone() });
    }
    let settings = EncodeSettings { fps: inputs.spec.output.fps, crf: inputs.spec.output.crf };
    progress.begin("encode", frames as u64, 0);
    let result =
        video::encode_png_sequence(&layout.frames_dir, frames, &layout.video, settings, |n| {
            progress.set(n as u64)
        });
    progress.set(frames as u64);
    progress.end();
    Ok(result?)
}
