//! Fitting a camera's apertures to the image's aspect ratio: the five
//! policies of UsdRenderSettingsBase `aspectRatioConformPolicy`, which a
//! camera table's `aspect_ratio_conform_policy` names and a USD stage's
//! render settings set.

/// How the apertures are fitted to the image's aspect ratio
/// (UsdRenderSettingsBase `aspectRatioConformPolicy`; amrcast renders
/// square pixels, so the image aspect is width / height).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize)]
pub enum ConformPolicy {
    /// Widen the aperture that is too narrow for the image, so the
    /// authored window fits inside the frame.
    #[serde(rename = "expandAperture")]
    ExpandAperture,
    /// Narrow the aperture that is too wide, so the frame fits inside the
    /// authored window.
    #[serde(rename = "cropAperture")]
    CropAperture,
    /// Change the horizontal aperture to match the image's aspect.
    #[serde(rename = "adjustApertureWidth")]
    AdjustApertureWidth,
    /// Change the vertical aperture to match the image's aspect.
    #[serde(rename = "adjustApertureHeight")]
    AdjustApertureHeight,
    /// The apertures as authored: the pixels take their shape from them.
    #[default]
    #[serde(rename = "adjustPixelAspectRatio")]
    AdjustPixelAspectRatio,
}

impl ConformPolicy {
    /// The UsdRender token, e.g. `"expandAperture"` (also the scene key's
    /// spelling).
    pub fn token(self) -> &'static str {
        match self {
            ConformPolicy::ExpandAperture => "expandAperture",
            ConformPolicy::CropAperture => "cropAperture",
            ConformPolicy::AdjustApertureWidth => "adjustApertureWidth",
            ConformPolicy::AdjustApertureHeight => "adjustApertureHeight",
            ConformPolicy::AdjustPixelAspectRatio => "adjustPixelAspectRatio",
        }
    }

    /// The policy a token names; `None` for anything else (case matters,
    /// as in USD).
    pub fn from_token(t: &str) -> Option<ConformPolicy> {
        [
            ConformPolicy::ExpandAperture,
            ConformPolicy::CropAperture,
            ConformPolicy::AdjustApertureWidth,
            ConformPolicy::AdjustApertureHeight,
            ConformPolicy::AdjustPixelAspectRatio,
        ]
        .into_iter()
        .find(|p| p.token() == t)
    }

    /// The apertures `[h, v]` fitted to an image of aspect `image`
    /// (width / height), as UsdRenderComputeSpec does: expandAperture
    /// widens the narrower side, cropAperture narrows the wider one, the
    /// adjust policies change the one they name. The offsets stay.
    pub fn apply(self, [h, v]: [f64; 2], image: f64) -> [f64; 2] {
        let aperture = h / v;
        let height = match self {
            ConformPolicy::AdjustPixelAspectRatio => return [h, v],
            ConformPolicy::AdjustApertureHeight => true,
            ConformPolicy::AdjustApertureWidth => false,
            ConformPolicy::ExpandAperture => aperture > image,
            ConformPolicy::CropAperture => aperture <= image,
        };
        if height {
            [h, h / image]
        } else {
            [v * image, v]
        }
    }
}
