//! Cooperative cancellation: the long loops of the analysis ask a [`Cancel`] whether to stop,
//! so a cancel, a shutdown or a deadline takes effect within a fraction of a second, not at the
//! end of a stage.

use std::sync::atomic::{AtomicBool, Ordering};

/// A flag the caller may raise from another thread; [`Cancel::NEVER`] is never raised.
#[derive(Debug, Clone, Copy)]
pub struct Cancel<'a>(Option<&'a AtomicBool>);

/// The work stopped because its [`Cancel`] was raised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("cancelled")]
pub struct Cancelled;

impl<'a> Cancel<'a> {
    /// Work that runs to its end.
    pub const NEVER: Cancel<'static> = Cancel(None);

    /// Work that stops once `flag` is true.
    pub fn on(flag: &'a AtomicBool) -> Self {
        Cancel(Some(flag))
    }

    /// Whether the flag was raised.
    pub fn raised(self) -> bool {
        self.0.is_some_and(|f| f.load(Ordering::Relaxed))
    }

    /// `Err(Cancelled)` once the flag was raised.
    ///
    /// # Errors
    /// [`Cancelled`] when the flag was raised.
    pub fn check(self) -> Result<(), Cancelled> {
        if self.raised() {
            Err(Cancelled)
        } else {
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn never_stays_clear_and_a_raised_flag_is_seen() {
        assert!(Cancel::NEVER.check().is_ok());
        let flag = AtomicBool::new(false);
        let c = Cancel::on(&flag);
        assert!(!c.raised());
        flag.store(true, Ordering::Relaxed);
        assert_eq!(c.check(), Err(Cancelled));
    }
}
