//! The join of two streams of one frame by its sequence number (observations with their
//! covariances, say): the first side waits in a small window until the second arrives.

use std::collections::VecDeque;

/// Samples of the first stream waiting for the second, keyed by frame sequence.
///
/// A second-stream sample for frame `n` takes the first-stream sample of frame `n` and drops every
/// waiting sample of an earlier frame (their partners will never come now: the streams are in
/// frame order). A first-stream sample arriving when the window is full pushes out the oldest.
#[derive(Debug)]
pub struct FrameJoin<A> {
    window: usize,
    pending: VecDeque<(u64, A)>,
    dropped: u64,
}

impl<A> FrameJoin<A> {
    /// A join keeping at most `window` (at least 1) first-stream samples waiting.
    #[must_use]
    pub fn new(window: usize) -> Self {
        Self {
            window: window.max(1),
            pending: VecDeque::with_capacity(window.max(1)),
            dropped: 0,
        }
    }

    /// A first-stream sample of frame `seq`.
    pub fn push(&mut self, seq: u64, a: A) {
        if self.pending.len() == self.window {
            self.pending.pop_front();
            self.dropped += 1;
        }
        self.pending.push_back((seq, a));
    }

    /// The first-stream sample of frame `seq` if it waits, dropping the older ones.
    pub fn take(&mut self, seq: u64) -> Option<A> {
        let i = self.pending.iter().position(|(s, _)| *s == seq)?;
        let (_, a) = self.pending.remove(i)?;
        let before = self.pending.len();
        self.pending.retain(|(s, _)| *s > seq);
        self.dropped += (before - self.pending.len()) as u64;
        Some(a)
    }

    /// First-stream samples dropped so far without a partner.
    #[must_use]
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Samples waiting.
    #[must_use]
    pub fn len(&self) -> usize {
        self.pending.len()
    }

    /// Whether none waits.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairs_by_frame_and_drops_the_stale() {
        let mut j = FrameJoin::new(3);
        for seq in [1, 2, 3] {
            j.push(seq, seq * 10);
        }
        assert_eq!(j.take(2), Some(20));
        // Frame 1 can no longer be paired.
        assert_eq!(j.take(1), None);
        assert_eq!(j.dropped(), 1);
        assert_eq!(j.len(), 1);
        // A partner for a frame never seen takes nothing.
        assert_eq!(j.take(9), None);
        // The window pushes out the oldest.
        for seq in [4, 5, 6] {
            j.push(seq, seq * 10);
        }
        assert_eq!(j.dropped(), 2);
        assert_eq!(j.take(3), None);
        assert_eq!(j.take(6), Some(60));
        assert!(j.is_empty());
    }
}
