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

    /// Encodes the image as an 8-bit RGB (or RGBA) PNG in memory.
    pub fn encode_png(&self, with_alpha: bool) -> Vec<u8> {
        use ::image::ImageEncoder;
        let mut out = Vec::new();
        let (data, kind) = if with_alpha {
            (self.to_rgba8(), ::image::ExtendedColorType::Rgba8)
        } else {
            (self.to_rgb8(), ::image::ExtendedColorType::Rgb8)
        };
        ::image::codecs::png::PngEncoder::new(&mut out)
            .write_image(&data, self.width, self.height, kind)
            .expect("encoding a PNG into memory cannot fail for a well-formed image");
        out
    }
}

fn to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
}
