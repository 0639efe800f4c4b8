//! Command-line names of library enums: the library's types stay free of
//! clap, and the command line takes them as they are (no mirrored enums).
//! The preview enums' names are in [`super::preview`].

use clap::builder::PossibleValue;
use clap::ValueEnum;

use crate::dist::Decomposition;

impl ValueEnum for Decomposition {
    fn value_variants<'a>() -> &'a [Self] {
        &[Decomposition::Chunks, Decomposition::Subtrees, Decomposition::Frames]
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(match self {
            Decomposition::Chunks => PossibleValue::new("chunks")
                .help("The view's front-to-back brick order cut into chunks of equal cost, one per rank"),
            Decomposition::Subtrees => {
                PossibleValue::new("subtrees").help("Breadth-first kD subtrees, one per rank, built once and kept")
            }
            Decomposition::Frames => PossibleValue::new("frames").help("Whole frames: rank k renders every N-th frame"),
        })
    }
}
