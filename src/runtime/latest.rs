//! A one-slot "newest wins" channel: the producer never blocks, and a
//! consumer that falls behind gets the latest value, not a backlog. Used for
//! camera output, where an old frame is worth less than none.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use crossbeam_channel::{bounded, Receiver, Sender, TrySendError};

/// The producing end; the consuming end is a plain `Receiver`.
pub struct LatestSender<T> {
    tx: Sender<T>,
    /// A second handle on the slot, used only to evict a stale value.
    evict: Receiver<T>,
    replaced: Arc<AtomicU64>,
}

/// A newest-wins channel and the counter of values replaced unread.
pub fn latest<T>() -> (LatestSender<T>, Receiver<T>, Arc<AtomicU64>) {
    let (tx, rx) = bounded(1);
    let replaced = Arc::new(AtomicU64::new(0));
    (LatestSender { tx, evict: rx.clone(), replaced: replaced.clone() }, rx, replaced)
}

impl<T> LatestSender<T> {
    /// Puts `value` in the slot, evicting an unread older one. Never blocks.
    /// (The sender keeps the slot alive itself, so a consumer that has gone
    /// away goes unnoticed here; the runtime's stop flag ends producers.)
    pub fn send(&self, mut value: T) {
        loop {
            match self.tx.try_send(value) {
                Ok(()) => return,
                Err(TrySendError::Disconnected(_)) => return,
                Err(TrySendError::Full(v)) => {
                    // The consumer may take the old value meanwhile; either
                    // way the slot frees up and the next try succeeds.
                    if self.evict.try_recv().is_ok() {
                        self.replaced.fetch_add(1, Ordering::Relaxed);
                    }
                    value = v;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn newest_value_wins_and_replacements_are_counted() {
        let (tx, rx, replaced) = latest();
        tx.send(1);
        tx.send(2);
        tx.send(3);
        assert_eq!(rx.try_recv(), Ok(3));
        assert!(rx.try_recv().is_err());
        assert_eq!(replaced.load(Ordering::Relaxed), 2);
    }

    #[test]
    fn a_concurrent_consumer_sees_increasing_values() {
        let (tx, rx, _) = latest();
        let producer = std::thread::spawn(move || {
            for i in 0..50_000u32 {
                tx.send(i);
            }
        });
        let mut last = None;
        while let Ok(v) = rx.recv() {
            assert!(last.is_none_or(|l| v > l), "{v} after {last:?}");
            last = Some(v);
        }
        producer.join().unwrap();
        assert_eq!(last, Some(49_999), "the final value is never lost");
    }
}
