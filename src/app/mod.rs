//! The application around the render core: sequence planning and writing
//! (`sequence`, with `plan` deciding which frame files a run writes),
//! progress bars (`progress`) and Ctrl-C handling (`interrupt`), the
//! preview command (`preview`) and the command-line names of library enums
//! (`cli`, the one place clap meets library types).

pub mod cli;
pub mod frame;
pub mod interrupt;
#[cfg(feature = "mpi")]
pub mod mpi;
mod plan;
pub mod preview;
pub mod progress;
pub mod sequence;
