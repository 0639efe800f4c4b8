//! The application around the render core: sequence planning and writing
//! (`sequence`), progress bars (`progress`) and Ctrl-C handling
//! (`interrupt`).

pub mod frame;
pub mod interrupt;
pub mod progress;
pub mod sequence;
