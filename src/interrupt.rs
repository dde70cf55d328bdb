//! Stopping long work early: a deadline and a cancel flag, checked between and inside
//! the stages of a fit or a render so that work nobody waits for any more ends soon.
//!
//! An [`Interrupt`] is cheap to clone and to check (an atomic load, and a clock read);
//! stages call [`Interrupt::check`] at their loop heads and return the
//! [`Error::Interrupted`] it gives. The default interrupt never fires.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use crate::error::{Error, Result};

/// A deadline and a cancel flag; either may be absent.
///
/// ```
/// use std::sync::{Arc, atomic::{AtomicBool, Ordering}};
/// use lensfit::interrupt::Interrupt;
/// let flag = Arc::new(AtomicBool::new(false));
/// let stop = Interrupt::new(None, Some(flag.clone()));
/// assert!(stop.check().is_ok());
/// flag.store(true, Ordering::Relaxed);
/// assert!(matches!(stop.check(), Err(lensfit::Error::Interrupted(_))));
/// ```
#[derive(Clone, Debug, Default)]
pub struct Interrupt {
    deadline: Option<Instant>,
    cancel: Option<Arc<AtomicBool>>,
}

impl Interrupt {
    /// Fires once `deadline` has passed or `cancel` is set.
    pub fn new(deadline: Option<Instant>, cancel: Option<Arc<AtomicBool>>) -> Interrupt {
        Interrupt { deadline, cancel }
    }

    /// Whether the cancel flag is set.
    pub fn cancelled(&self) -> bool {
        self.cancel
            .as_ref()
            .is_some_and(|c| c.load(Ordering::Relaxed))
    }

    /// Whether the deadline has passed (reads the clock).
    pub fn expired(&self) -> bool {
        self.deadline.is_some_and(|d| Instant::now() >= d)
    }

    /// Whether the work must stop now.
    pub fn fired(&self) -> bool {
        self.cancelled() || self.expired()
    }

    /// [`Error::Interrupted`] saying why when the work must stop now, `Ok` otherwise.
    pub fn check(&self) -> Result<()> {
        if self.cancelled() {
            Err(Error::Interrupted("the request was cancelled"))
        } else if self.expired() {
            Err(Error::Interrupted("the request passed its deadline"))
        } else {
            Ok(())
        }
    }
}
