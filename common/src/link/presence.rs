//! Liveliness as presence: a token's delete counts only when no put of the
//! same token follows within [`FLICKER`]. zenoh declares a peer's tokens
//! again when it sets their transport up again, and both sides then see the
//! other's token go and come back within milliseconds (seen on mutual-TLS
//! links just after a worker joins: a delete, then a put 10 to 20 ms
//! later); a process or a connection that is gone stays gone.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// How long a vanished token has to come back before its holder is taken to
/// be gone.
pub const FLICKER: Duration = Duration::from_secs(1);

/// One token's liveliness samples, counted.
#[derive(Clone, Debug, Default)]
pub struct Presence(Arc<AtomicU64>);

impl Presence {
    /// Notes a put: the token is there (again).
    pub fn put(&self) {
        self.0.fetch_add(1, Ordering::SeqCst);
    }

    /// Notes a liveliness sample of the token: a delete calls `gone` as
    /// [`Presence::delete`] does, anything else is a put.
    pub fn sample(&self, kind: zenoh::sample::SampleKind, gone: impl FnOnce() + Send + 'static) {
        if kind == zenoh::sample::SampleKind::Delete {
            self.delete(gone);
        } else {
            self.put();
        }
    }

    /// Notes a delete, and calls `gone` [`FLICKER`] later (on a thread of
    /// its own) unless another sample of the token came in between.
    pub fn delete(&self, gone: impl FnOnce() + Send + 'static) {
        let seen = self.0.fetch_add(1, Ordering::SeqCst) + 1;
        let count = self.0.clone();
        std::thread::spawn(move || {
            std::thread::sleep(FLICKER);
            if count.load(Ordering::SeqCst) == seen {
                gone();
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicBool;
    use std::time::Instant;

    /// A delete followed by a put never counts; a delete alone does, once
    /// the flicker is over.
    #[test]
    fn a_token_back_within_the_flicker_is_still_there() {
        let flag = |p: &Presence| {
            let set = Arc::new(AtomicBool::new(false));
            let s = set.clone();
            p.delete(move || s.store(true, Ordering::SeqCst));
            set
        };
        let (back, gone) = (Presence::default(), Presence::default());
        let back_gone = flag(&back);
        back.put();
        let gone_gone = flag(&gone);
        let start = Instant::now();
        while !gone_gone.load(Ordering::SeqCst) && start.elapsed() < 30 * FLICKER {
            std::thread::sleep(FLICKER / 10);
        }
        assert!(gone_gone.load(Ordering::SeqCst), "a token that stayed away");
        assert!(start.elapsed() >= FLICKER / 2);
        std::thread::sleep(FLICKER / 2);
        assert!(!back_gone.load(Ordering::SeqCst), "a token that came back");
    }
}
