//! Batches of a per-period stream for its observers: a stream that closes the control loop
//! (the twin's states, the controller's setpoints) goes to its one reader a message a
//! period, and the same items gathered into batch messages ([`crate::msg::StateBatch`],
//! [`crate::msg::SetpointBatch`]) go to everyone else who watches. Each observer of the
//! single messages cost the lockstep loop one more delivery a period: a subscriber that did
//! nothing with them made a lockstep period 1.46× as long on a 2-core host, as long as the
//! ROS 2 bridge did (docs/benchmarks.md); an observer of batches costs one delivery in
//! [`PER_BATCH`].

use zenoh::Wait;
use zenoh::pubsub::Publisher;

use crate::codec::Message;
use crate::msg::PER_BATCH;

/// Gathers items of type `T` and publishes them as batch messages `M`.
pub struct Batcher<T, M> {
    items: Vec<T>,
    publisher: Publisher<'static>,
    make: fn(Vec<T>) -> M,
}

impl<T, M: Message> Batcher<T, M> {
    /// Batches published on `publisher`, each made of its items by `make`.
    pub fn new(publisher: Publisher<'static>, make: fn(Vec<T>) -> M) -> Batcher<T, M> {
        Batcher {
            items: Vec::with_capacity(PER_BATCH),
            publisher,
            make,
        }
    }

    /// Adds `item`; the batch goes out when it holds [`PER_BATCH`] items, or now if
    /// `close` (real time, where each item goes alone; a reset; the first item).
    pub fn push(&mut self, item: T, close: bool) {
        self.items.push(item);
        if close || self.items.len() >= PER_BATCH {
            self.flush();
        }
    }

    /// Whether nothing is gathered.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Sends what is gathered, if anything (the loop idles: observers get the last items).
    pub fn flush(&mut self) {
        if self.items.is_empty() {
            return;
        }
        let items = std::mem::replace(&mut self.items, Vec::with_capacity(PER_BATCH));
        let batch = (self.make)(items);
        if let Err(e) = self.publisher.put(batch.encode()).wait() {
            tracing::warn!("publishing a {}: {e}", M::KIND);
        }
    }
}

// A full lockstep batch is a valid one.
const _: () = assert!(crate::msg::MAX_BATCH >= PER_BATCH);

#[cfg(test)]
mod tests {
    use crate::codec::Message;
    use crate::msg::{JointState, MAX_BATCH, StateBatch, StateFlags};

    fn batch(n: usize) -> StateBatch {
        let state = |k: usize| JointState {
            schema: JointState::VERSION,
            step: k as u64,
            sim_time: k as f64 * 1e-3,
            q: [0.1; 8],
            qd: [0.0; 8],
            current: [0.5; 8],
            torque: [1.0; 8],
            flags: StateFlags::ENABLED,
        };
        StateBatch {
            schema: StateBatch::VERSION,
            states: (0..n).map(state).collect(),
        }
    }

    #[test]
    fn a_batch_holds_one_to_max_valid_states() {
        for n in [1, MAX_BATCH] {
            assert_eq!(StateBatch::decode(&batch(n).encode()).unwrap(), batch(n));
        }
        for n in [0, MAX_BATCH + 1] {
            assert!(
                StateBatch::decode(&batch(n).encode()).is_err(),
                "{n} states"
            );
        }
        let mut bad = batch(3);
        bad.states[1].q[4] = f64::NAN;
        assert!(StateBatch::decode(&bad.encode()).is_err());
    }
}
