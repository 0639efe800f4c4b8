//! What a render hands to the outside world: the film ([`Image`]) and the
//! OpenEXR writer ([`write_exr`], [`write_exr_stereo`]).
//!
//! The exact EXR layout (channel names, `multiView`, pixel types, header
//! attributes) is documented in [`exr`].

pub mod display;
pub mod exr;
pub(crate) mod exr_order;
pub mod image;
pub mod normalize;
pub mod order_stats;
pub mod preview;

pub use self::exr::{
    read_exr_rgba, write_exr, write_exr_stereo, AttrValue, Compression, ExrOptions, PixelType, HALF_MAX, STEREO_VIEWS,
};
pub use self::image::{Aov, Image};
