//! The display transform: scene-linear, premultiplied RGBA → the 8- or
//! 16-bit sRGB code values a preview PNG/TIFF holds.
//!
//! For each pixel and each of R, G, B (docs/compositing.md, "Previews and
//! the display transform"):
//!
//! 1. composite over black: the RGB of premultiplied RGBA *is* the colour
//!    over black, so alpha is simply dropped;
//! 2. multiply by the exposure scale `s` ([`exposure_scale`]: the
//!    normalisation scale times `2^EV`);
//! 3. (anaglyph only: mix the two eyes with the Dubois matrices, still in
//!    linear light; see `preview`);
//! 4. the sRGB OETF of IEC 61966-2-1 ([`srgb_oetf`]);
//! 5. clamp to [0, 1];
//! 6. quantise to `0..=2^bits − 1`, rounding to nearest (half up):
//!    [`quantize_u8`], [`quantize_u16`].
//!
//! Steps 4–5 are [`encode`]. The OETF is evaluated in `f64`, so the code
//! values are exactly what the formula gives.

/// sRGB opto-electronic transfer function (IEC 61966-2-1, piecewise):
/// `12.92·v` for `v ≤ 0.0031308`, else `1.055·v^(1/2.4) − 0.055`.
/// Not clamped: negative input stays negative, input above 1 maps above 1.
pub fn srgb_oetf(v: f64) -> f64 {
    if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

/// Steps 4–5: the sRGB-encoded value of linear `v` (already scaled),
/// clamped to [0, 1]. `+∞` encodes as 1; NaN (never passed by `preview`,
/// which refuses non-finite input) as 0.
pub fn encode(v: f32) -> f64 {
    let e = srgb_oetf(f64::from(v));
    if e.is_nan() {
        0.0
    } else {
        e.clamp(0.0, 1.0)
    }
}

/// Step 6 for 8-bit files: `round(e · 255)` of an encoded value in [0, 1].
pub fn quantize_u8(e: f64) -> u8 {
    (e.clamp(0.0, 1.0) * 255.0 + 0.5).floor() as u8
}

/// Step 6 for 16-bit files: `round(e · 65535)` of an encoded value in [0, 1].
pub fn quantize_u16(e: f64) -> u16 {
    (e.clamp(0.0, 1.0) * 65535.0 + 0.5).floor() as u16
}

/// The factor linear RGB is multiplied by: the normalisation scale times
/// `2^exposure` (exposure in stops, EV).
pub fn exposure_scale(normalization: f32, exposure: f32) -> f32 {
    (f64::from(normalization) * 2f64.powf(f64::from(exposure))) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn oetf_matches_the_standard() {
        assert_eq!(srgb_oetf(0.0), 0.0);
        assert!((srgb_oetf(1.0) - 1.0).abs() < 1e-12);
        // the two pieces meet (to 4 digits) at the break point
        let b = 0.003_130_8;
        assert!((12.92 * b - (1.055 * f64::powf(b, 1.0 / 2.4) - 0.055)).abs() < 1e-6);
        assert_eq!(quantize_u8(encode(0.5)), 188);
        assert_eq!(quantize_u8(encode(0.18)), 118);
        assert_eq!(quantize_u8(encode(-1.0)), 0);
        assert_eq!(quantize_u8(encode(7.0)), 255);
        assert_eq!(quantize_u8(encode(f32::INFINITY)), 255);
        assert_eq!(quantize_u16(encode(1.0)), 65535);
        assert_eq!(quantize_u16(encode(0.0)), 0);
    }

    #[test]
    fn exposure_is_in_stops() {
        assert_eq!(exposure_scale(1.0, 0.0), 1.0);
        assert_eq!(exposure_scale(0.5, 1.0), 1.0);
        assert_eq!(exposure_scale(3.0, -2.0), 0.75);
    }
}
