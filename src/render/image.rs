//! Rendered images: linear RGBA in f32, and their 8-bit encodings.

/// An RGBA image, row-major from the top-left pixel, four f32 values a pixel. Colour is what the
/// rasteriser blended (C + T·background); alpha is 1 − T.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<f32>,
}

impl Image {
    pub fn new(width: u32, height: u32) -> Self {
        Self { width, height, rgba: vec![0.0; width as usize * height as usize * 4] }
    }

    /// An opaque image from RGB values (three a pixel, row-major), such as a scored render.
    ///
    /// # Panics
    /// When `rgb` does not hold `width · height · 3` values.
    pub fn from_rgb(rgb: &[f32], width: u32, height: u32) -> Self {
        assert_eq!(rgb.len(), width as usize * height as usize * 3, "three values a pixel");
        let rgba = rgb.chunks_exact(3).flat_map(|p| [p[0], p[1], p[2], 1.0]).collect();
        Self { width, height, rgba }
    }

    /// The RGBA value of pixel (x, y).
    pub fn pixel(&self, x: u32, y: u32) -> [f32; 4] {
        let i = (y as usize * self.width as usize + x as usize) * 4;
        [self.rgba[i], self.rgba[i + 1], self.rgba[i + 2], self.rgba[i + 3]]
    }

    /// 8-bit RGB, values clamped to [0, 1] and rounded.
    pub fn to_rgb8(&self) -> Vec<u8> {
        self.rgba.chunks_exact(4).flat_map(|p| [to_u8(p[0]), to_u8(p[1]), to_u8(p[2])]).collect()
    }

    /// 8-bit RGBA, values clamped to [0, 1] and rounded.
    pub fn to_rgba8(&self) -> Vec<u8> {
        self.rgba.iter().map(|&v| to_u8(v)).collect()
    }

    /// The image in 8 bits a channel ([`to_u8`]).
    pub fn to_image8(&self) -> Image8 {
        Image8 { width: self.width, height: self.height, rgba: self.to_rgba8() }
    }

    /// Encodes the image as an 8-bit RGB (or RGBA) PNG in memory.
    pub fn encode_png(&self, with_alpha: bool) -> Vec<u8> {
        self.to_image8().encode_png(with_alpha)
    }
}

/// An image in 8 bits a channel, RGBA, row-major from the top-left pixel: what frames are
/// written as, and what a GPU renderer copies back (a quarter of the f32 image's bytes).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image8 {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<u8>,
}

impl Image8 {
    /// Encodes the image as an RGB (or RGBA) PNG in memory.
    pub fn encode_png(&self, with_alpha: bool) -> Vec<u8> {
        use ::image::ImageEncoder;
        let mut out = Vec::new();
        let (data, kind) = if with_alpha {
            (std::borrow::Cow::Borrowed(&self.rgba[..]), ::image::ExtendedColorType::Rgba8)
        } else {
            let rgb = self.rgba.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect();
            (std::borrow::Cow::Owned(rgb), ::image::ExtendedColorType::Rgb8)
        };
        ::image::codecs::png::PngEncoder::new(&mut out)
            .write_image(&data, self.width, self.height, kind)
            .expect("encoding a PNG into memory cannot fail for a well-formed image");
        out
    }
}

/// A channel in 8 bits: clamped to [0, 1], scaled by 255 and rounded half up (NaN: 0).
pub fn to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
}

/// For each 8-bit level k, the least f32 that [`to_u8`] takes to k or above (level 0: 0), so
/// a device reproduces the host's rounding with comparisons alone, whatever its compiler does
/// to `v · 255 + 0.5` (a fused multiply–add rounds once, not twice, and can land a tie on the
/// other side).
pub fn u8_thresholds() -> [f32; 256] {
    let mut out = [0.0f32; 256];
    for (k, t) in out.iter_mut().enumerate().skip(1) {
        // to_u8 is monotone in v, and so in the bits of a v in [0, 1].
        let (mut lo, mut hi) = (0u32, 1.0f32.to_bits());
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            if usize::from(to_u8(f32::from_bits(mid))) >= k { hi = mid } else { lo = mid + 1 }
        }
        *t = f32::from_bits(lo);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_threshold_is_the_least_value_of_its_level() {
        let t = u8_thresholds();
        assert_eq!(t[0], 0.0);
        for (k, &least) in t.iter().enumerate().skip(1) {
            let below = f32::from_bits(least.to_bits() - 1);
            assert!(usize::from(to_u8(least)) >= k, "{k}: {least}");
            assert!(usize::from(to_u8(below)) < k, "{k}: {below}");
            // Near the tie (k − ½) / 255, where the rounding is decided.
            assert!((least - (k as f32 - 0.5) / 255.0).abs() < 1e-6, "{k}: {least}");
        }
    }

    #[test]
    fn an_8_bit_image_encodes_as_the_f32_image_it_came_from() {
        let rgb: Vec<f32> = (0..5 * 3 * 3).map(|i| i as f32 / 44.0 - 0.1).collect();
        let image = Image::from_rgb(&rgb, 5, 3);
        for alpha in [false, true] {
            assert_eq!(image.to_image8().encode_png(alpha), image.encode_png(alpha));
        }
        assert_eq!(image.to_image8().rgba, image.to_rgba8());
    }
}
