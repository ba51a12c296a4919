//! camera-ingest's pacing without its ports: when each event is due at a real-time
//! factor, which frame a lossless run must see acknowledged before it goes on, and where
//! a resumed stream starts. `main.rs` sleeps and publishes; the tests here drive it.

use std::time::Duration;

/// Real-time pacing: an event stamped `stamp_ns` goes out `(stamp_ns − t0) / rtf` after
/// the start; at `rtf = 0` everything is due at once (lossless runs pace on acks).
#[derive(Debug, Clone, Copy)]
pub struct Pacer {
    t0_ns: u64,
    rtf: f64,
}

impl Pacer {
    /// Pacing from the first event's stamp at real-time factor `rtf` (≥ 0).
    pub fn new(first_stamp_ns: u64, rtf: f64) -> Self {
        Self {
            t0_ns: first_stamp_ns,
            rtf,
        }
    }

    /// How long to sleep before the event stamped `stamp_ns`, `elapsed` after the start.
    pub fn wait(&self, stamp_ns: u64, elapsed: Duration) -> Duration {
        if self.rtf <= 0.0 {
            return Duration::ZERO;
        }
        let due =
            Duration::from_secs_f64(stamp_ns.saturating_sub(self.t0_ns) as f64 * 1e-9 / self.rtf);
        due.saturating_sub(elapsed)
    }
}

/// Lossless pacing: after a frame goes out, its acknowledgement (its plane, or the pose
/// derived from it) is awaited once the odometry up to its stamp is out (the grid needs
/// it to apply the plane), at the latest before the next frame.
#[derive(Debug, Clone, Default)]
pub struct AckGate {
    owed: Option<(u64, u64)>,
    last_odometry_ns: Option<u64>,
}

impl AckGate {
    /// A frame `seq` stamped `stamp_ns` went out.
    pub fn on_frame(&mut self, seq: u64, stamp_ns: u64) {
        self.owed = Some((seq, stamp_ns));
    }

    /// An odometry reading stamped `stamp_ns` went out.
    pub fn on_odometry(&mut self, stamp_ns: u64) {
        self.last_odometry_ns = Some(stamp_ns);
    }

    /// Before the next event (`next_is_frame` when it is a frame): the frame whose
    /// acknowledgement must be awaited now, if any; it is then no longer owed.
    pub fn before_next(&mut self, next_is_frame: bool) -> Option<u64> {
        let (seq, stamp_ns) = self.owed?;
        let odometry_out = self.last_odometry_ns.is_some_and(|t| t >= stamp_ns);
        (odometry_out || next_is_frame).then(|| {
            self.owed = None;
            seq
        })
    }

    /// At the end of the stream: the last frame, if still owed.
    pub fn finish(&mut self) -> Option<u64> {
        self.owed.take().map(|(seq, _)| seq)
    }
}

/// The newest acknowledgement after `acked`, from the source seqs `seen`, counting only
/// those up to `upto` (larger ones are a previous run's, left in a topic's history).
pub fn newest_ack(
    acked: Option<u64>,
    seen: impl IntoIterator<Item = u64>,
    upto: u64,
) -> Option<u64> {
    seen.into_iter()
        .filter(|&s| s <= upto)
        .fold(acked, |a, s| Some(a.map_or(s, |a| a.max(s))))
}

/// What a resumed stream still has to publish: the events stamped after `after_ns` (the
/// last frame a crashed predecessor published), in order.
pub fn resume<E>(events: &mut Vec<(u64, E)>, after_ns: u64) {
    events.retain(|e| e.0 > after_ns);
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn events_are_due_at_their_stamp_over_the_real_time_factor() {
        let p = Pacer::new(1000 * MS, 2.0);
        // 400 ms of data at ×2 is due 200 ms after the start.
        assert_eq!(
            p.wait(1400 * MS, Duration::ZERO),
            Duration::from_millis(200)
        );
        assert_eq!(
            p.wait(1400 * MS, Duration::from_millis(150)),
            Duration::from_millis(50)
        );
        // Late: no sleep, never negative.
        assert_eq!(p.wait(1400 * MS, Duration::from_secs(1)), Duration::ZERO);
        // An event stamped before the first (a clock step back) is due at once.
        assert_eq!(p.wait(10, Duration::ZERO), Duration::ZERO);
        let fast = Pacer::new(0, 0.0);
        assert_eq!(fast.wait(u64::MAX, Duration::ZERO), Duration::ZERO);
    }

    #[test]
    fn a_frame_is_awaited_once_its_odometry_is_out_or_before_the_next_frame() {
        let mut g = AckGate::default();
        assert_eq!(g.before_next(true), None, "nothing owed yet");
        g.on_odometry(90);
        g.on_frame(0, 100);
        // Odometry up to 100 is not out yet: an odometry event may go first.
        assert_eq!(g.before_next(false), None);
        g.on_odometry(100);
        assert_eq!(g.before_next(false), Some(0));
        assert_eq!(g.before_next(false), None, "awaited once");
        // The next frame comes before the odometry reached the owed one's stamp.
        g.on_frame(1, 200);
        g.on_odometry(150);
        assert_eq!(g.before_next(false), None);
        assert_eq!(g.before_next(true), Some(1));
        g.on_frame(2, 300);
        assert_eq!(g.finish(), Some(2));
        assert_eq!(g.finish(), None);
    }

    #[test]
    fn acks_count_only_up_to_the_frame_awaited() {
        assert_eq!(newest_ack(None, [3, 1, 2], 5), Some(3));
        // A previous run's seq 40 in the pose history is not an ack of frame 5.
        assert_eq!(newest_ack(Some(2), [40, 4], 5), Some(4));
        assert_eq!(newest_ack(Some(2), [], 5), Some(2));
        assert_eq!(newest_ack(None, [9], 5), None);
    }

    #[test]
    fn a_resumed_stream_starts_after_the_last_published_frame() {
        let mut ev = vec![(10, 'a'), (20, 'b'), (30, 'c')];
        resume(&mut ev, 20);
        assert_eq!(ev, vec![(30, 'c')]);
    }
}
