//! How much memory a dataset or an image may claim, checked before the
//! buffers are allocated, so a file that lies about its sizes (or a scene
//! asking for a million-pixel-square image) is refused with a message
//! instead of aborting the process when the allocation fails.
//!
//! The budget is `AMRCAST_MAX_MEMORY` (bytes, or with a `K`, `M`, `G` or `T`
//! suffix, powers of 1024) when set, else `MemAvailable` from
//! `/proc/meminfo`, else [`FALLBACK_BUDGET`].

use std::fmt;

/// Environment variable overriding the memory budget.
pub const MEMORY_ENV: &str = "AMRCAST_MAX_MEMORY";

/// The budget when neither the environment nor `/proc/meminfo` gives one.
pub const FALLBACK_BUDGET: u64 = 64 << 30;

/// The budget in bytes and where it came from.
pub fn memory_budget() -> (u64, String) {
    if let Ok(v) = std::env::var(MEMORY_ENV) {
        if let Some(b) = parse_bytes(&v) {
            return (b, format!("{MEMORY_ENV}={v}"));
        }
    }
    if let Ok(text) = std::fs::read_to_string("/proc/meminfo") {
        let kb = text
            .lines()
            .find_map(|l| l.strip_prefix("MemAvailable:"))
            .and_then(|r| r.trim().trim_end_matches("kB").trim().parse::<u64>().ok());
        if let Some(kb) = kb {
            return (kb.saturating_mul(1024), format!("MemAvailable in /proc/meminfo; set {MEMORY_ENV} to change"));
        }
    }
    (FALLBACK_BUDGET, format!("the default limit; set {MEMORY_ENV} to change"))
}

fn parse_bytes(s: &str) -> Option<u64> {
    let s = s.trim();
    let (num, shift) = match s.char_indices().last()? {
        (i, 'K' | 'k') => (&s[..i], 10),
        (i, 'M' | 'm') => (&s[..i], 20),
        (i, 'G' | 'g') => (&s[..i], 30),
        (i, 'T' | 't') => (&s[..i], 40),
        _ => (s, 0),
    };
    num.trim().parse::<u64>().ok()?.checked_mul(1u64 << shift)
}

/// A byte count for messages ("4.0 TB").
pub struct Bytes(pub u128);

impl fmt::Display for Bytes {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let b = self.0 as f64;
        for (unit, scale) in [("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)] {
            if b >= scale {
                return write!(f, "{:.1} {unit}", b / scale);
            }
        }
        write!(f, "{} bytes", self.0)
    }
}

/// Refuses `bytes` (what `what` would allocate) when above the budget. The
/// error reads "`what` needs X, more than the Y budget (source)".
pub fn check_memory(bytes: u128, what: impl fmt::Display) -> anyhow::Result<()> {
    let (budget, source) = memory_budget();
    if bytes > budget as u128 {
        anyhow::bail!(
            "{what} needs {} of memory, more than the {} available ({source})",
            Bytes(bytes),
            Bytes(budget as u128)
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_and_print() {
        assert_eq!(parse_bytes("512M"), Some(512 << 20));
        assert_eq!(parse_bytes("1000"), Some(1000));
        assert_eq!(parse_bytes("x"), None);
        assert_eq!(Bytes(4_000_000_000_000).to_string(), "4.0 TB");
        assert!(check_memory(u128::MAX, "a test").unwrap_err().to_string().starts_with("a test needs"));
        check_memory(1, "a byte").unwrap();
    }
}
