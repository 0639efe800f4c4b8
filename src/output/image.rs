//! The film: what one rendered view hands to the writers.
//!
//! Pixels are premultiplied RGBA in scene-linear units, row-major, with row 0
//! at the **top** of the image (the way EXR, PNG and every compositor store
//! scan lines). Optional AOV planes (depth, optical depth, transmittance, …)
//! are single-channel `f32` images of the same size.

use anyhow::{bail, ensure};

/// A rendered view: premultiplied RGBA (scene-linear), row-major, row 0 = top
/// of the image, plus optional named AOV planes.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Columns, pixels.
    pub width: usize,
    /// Rows, pixels.
    pub height: usize,
    /// `width * height` pixels, `rgba[y * width + x]`, RGB premultiplied by A.
    pub rgba: Vec<[f32; 4]>,
    /// Extra planes (depth, optical depth, transmittance, …), written after
    /// RGBA in this order; empty for a plain render.
    pub aovs: Vec<Aov>,
}

/// One extra single-channel plane, written as channel `<layer>.<channel>`
/// (mono) or `<layer>.<view>.<channel>` (stereo), e.g. `depth.Z`.
#[derive(Clone, Debug, PartialEq)]
pub struct Aov {
    /// Layer name, e.g. `"depth"`. Non-empty; may itself contain dots
    /// (nested layers), but no view name may be its last component.
    pub layer: String,
    /// Channel name within the layer, e.g. `"Z"`. Non-empty, no dots.
    pub channel: String,
    /// `width * height` values, same order as [`Image::rgba`].
    pub values: Vec<f32>,
}

impl Image {
    /// A fully transparent (all-zero) image without AOVs.
    pub fn new(width: usize, height: usize) -> Image {
        Image { width, height, rgba: vec![[0.0; 4]; width * height], aovs: Vec::new() }
    }

    /// Index of pixel (x, y) in [`Image::rgba`]; y = 0 is the top row.
    pub fn index(&self, x: usize, y: usize) -> usize {
        debug_assert!(x < self.width && y < self.height);
        y * self.width + x
    }

    /// Pixel (x, y), y = 0 at the top.
    pub fn pixel(&self, x: usize, y: usize) -> [f32; 4] {
        self.rgba[self.index(x, y)]
    }

    /// Mutable pixel (x, y), y = 0 at the top.
    pub fn pixel_mut(&mut self, x: usize, y: usize) -> &mut [f32; 4] {
        let i = self.index(x, y);
        &mut self.rgba[i]
    }

    /// The AOV plane of `layer`, if any.
    pub fn aov(&self, layer: &str) -> Option<&Aov> {
        self.aovs.iter().find(|a| a.layer == layer)
    }

    /// Checks the shape (non-zero size, buffer lengths, AOV names) and that
    /// every value is finite. Errors name the first offending pixel as
    /// `(x, y)` with y = 0 at the top.
    pub fn validate(&self) -> anyhow::Result<()> {
        ensure!(
            self.width > 0 && self.height > 0,
            "image is {}x{}; width and height must be > 0",
            self.width,
            self.height
        );
        let n = self.width.checked_mul(self.height).ok_or_else(|| anyhow::anyhow!("image size overflows"))?;
        ensure!(
            self.rgba.len() == n,
            "RGBA buffer holds {} pixels, but a {}x{} image needs {n}",
            self.rgba.len(),
            self.width,
            self.height
        );
        for (i, px) in self.rgba.iter().enumerate() {
            for (c, v) in px.iter().enumerate() {
                if !v.is_finite() {
                    bail!(
                        "pixel (x={}, y={}) channel {} is {v}; refusing to write non-finite values",
                        i % self.width,
                        i / self.width,
                        ["R", "G", "B", "A"][c]
                    );
                }
            }
        }
        for (k, aov) in self.aovs.iter().enumerate() {
            let name = format!("{}.{}", aov.layer, aov.channel);
            ensure!(!aov.layer.is_empty(), "AOV {name}: layer name is empty");
            ensure!(
                !aov.channel.is_empty() && !aov.channel.contains('.'),
                "AOV {name}: channel name must be non-empty and contain no '.'"
            );
            ensure!(aov.layer.split('.').all(|p| !p.is_empty()), "AOV {name}: layer name has an empty component");
            ensure!(
                name.is_ascii() && !name.chars().any(|c| c.is_ascii_control()),
                "AOV {name}: names must be printable ASCII"
            );
            ensure!(
                aov.values.len() == n,
                "AOV {name} holds {} values, but a {}x{} image needs {n}",
                aov.values.len(),
                self.width,
                self.height
            );
            if self.aovs[..k].iter().any(|o| o.layer == aov.layer && o.channel == aov.channel) {
                bail!("AOV {name} appears twice");
            }
            if let Some(i) = aov.values.iter().position(|v| !v.is_finite()) {
                bail!(
                    "AOV {name} pixel (x={}, y={}) is {}; refusing to write non-finite values",
                    i % self.width,
                    i / self.width,
                    aov.values[i]
                );
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validate_names_the_first_bad_pixel() {
        let mut im = Image::new(3, 2);
        im.pixel_mut(2, 1)[1] = f32::NAN;
        im.pixel_mut(1, 1)[3] = f32::INFINITY;
        let e = format!("{:#}", im.validate().unwrap_err());
        assert!(e.contains("pixel (x=1, y=1) channel A is inf"), "{e}");
    }

    #[test]
    fn validate_checks_shape_and_aovs() {
        assert!(Image::new(0, 4).validate().is_err());
        let mut im = Image::new(2, 2);
        im.rgba.pop();
        assert!(im.validate().is_err());
        let mut im = Image::new(2, 2);
        im.aovs.push(Aov { layer: "depth".into(), channel: "Z".into(), values: vec![1.0; 3] });
        assert!(format!("{:#}", im.validate().unwrap_err()).contains("holds 3 values"));
        im.aovs[0].values.push(2.0);
        im.validate().unwrap();
        im.aovs.push(im.aovs[0].clone());
        assert!(format!("{:#}", im.validate().unwrap_err()).contains("twice"));
        im.aovs[1].channel = "a.b".into();
        assert!(im.validate().is_err());
    }
}
