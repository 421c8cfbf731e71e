//! The comparison strip of one object and operator: ground truth | each row | the error map of
//! Ours, side by side, so a person sees what the numbers say.

use crate::render::Image;

/// Black pixels between panels.
pub const GAP: u32 = 4;

/// The error map's gain: a mean absolute error of 1/GAIN per channel is drawn at full heat.
pub const ERROR_GAIN: f32 = 4.0;

/// Panels (`width · height · 3` RGB values each, all of one size) side by side on black, with
/// [`GAP`] pixels between them.
///
/// # Panics
/// When a panel does not hold `width · height · 3` values.
pub fn strip(panels: &[&[f32]], width: u32, height: u32) -> Image {
    let n = panels.len() as u32;
    let total_width = n * width + n.saturating_sub(1) * GAP;
    let mut image = Image::new(total_width, height);
    for rgba in image.rgba.chunks_exact_mut(4) {
        rgba[3] = 1.0;
    }
    let (w, h) = (width as usize, height as usize);
    for (k, panel) in panels.iter().enumerate() {
        assert_eq!(panel.len(), w * h * 3, "strip panel {k} is not {width}×{height}");
        let x0 = k * (w + GAP as usize);
        for y in 0..h {
            for x in 0..w {
                let src = 3 * (y * w + x);
                let dst = 4 * (y * total_width as usize + x0 + x);
                image.rgba[dst..dst + 3].copy_from_slice(&panel[src..src + 3]);
            }
        }
    }
    image
}

/// The error map of `render` against `truth`: per pixel the mean absolute difference over the
/// channels, times [`ERROR_GAIN`], through a black–red–yellow–white heat ramp.
///
/// # Panics
/// When the images differ in length.
pub fn error_map(render: &[f32], truth: &[f32]) -> Vec<f32> {
    assert_eq!(render.len(), truth.len(), "error map of images of different sizes");
    render
        .chunks_exact(3)
        .zip(truth.chunks_exact(3))
        .flat_map(|(a, b)| {
            let e = a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f32>() / 3.0;
            heat((e * ERROR_GAIN).clamp(0.0, 1.0))
        })
        .collect()
}

/// Black (0) → red (1/3) → yellow (2/3) → white (1).
fn heat(t: f32) -> [f32; 3] {
    let r = (3.0 * t).min(1.0);
    let g = (3.0 * t - 1.0).clamp(0.0, 1.0);
    let b = (3.0 * t - 2.0).clamp(0.0, 1.0);
    [r, g, b]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn panels_sit_side_by_side_with_gaps() {
        let a = vec![0.25f32; 2 * 3 * 3];
        let b = vec![0.75f32; 2 * 3 * 3];
        let img = strip(&[&a, &b], 2, 3);
        assert_eq!((img.width, img.height), (2 + GAP + 2, 3));
        let px = |x: usize, y: usize| &img.rgba[4 * (y * img.width as usize + x)..][..4];
        assert_eq!(px(1, 2), &[0.25, 0.25, 0.25, 1.0]);
        assert_eq!(px(2, 0), &[0.0, 0.0, 0.0, 1.0]);
        assert_eq!(px(2 + GAP as usize, 1), &[0.75, 0.75, 0.75, 1.0]);
    }

    #[test]
    fn error_map_is_black_where_images_agree_and_hot_where_they_differ() {
        let truth = [0.5, 0.5, 0.5, 0.0, 0.0, 0.0, 0.2, 0.2, 0.2];
        let render = [0.5, 0.5, 0.5, 1.0, 1.0, 1.0, 0.2, 0.2, 0.2 + 0.25];
        let map = error_map(&render, &truth);
        assert_eq!(&map[0..3], &[0.0, 0.0, 0.0]);
        assert_eq!(&map[3..6], &[1.0, 1.0, 1.0]);
        // Mean error 0.25 / 3 times 4 = 1/3: full red, no green.
        assert!((map[6] - 1.0).abs() < 1e-6 && map[7].abs() < 1e-6 && map[8] == 0.0, "{map:?}");
    }
}
