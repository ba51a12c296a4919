//! The restart policy as a pure type: what the supervisor does about a service's death.

use dmloc_config::ServicePolicy;
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// What the supervisor does about a death.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// Start it again after this delay (zero: at once).
    Restart(Duration),
    /// The crash-loop budget is spent: the service is failed.
    GiveUp,
}

/// The restart policy's state for one service, as a pure type.
///
/// A death after the service had been healthy (publishing for `healthy_after_s`) is an
/// independent failure: restart at once, the backoff starts over and the budget is
/// untouched. Any other death is part of a crash loop: at most `max_restarts` of them
/// within `window_s`, each delayed by `delay_ms` doubled per earlier one in the window,
/// up to `max_delay_ms`.
#[derive(Debug, Default)]
pub struct RestartBudget {
    /// Crash-loop restarts inside the policy's window, oldest first.
    recent: VecDeque<Instant>,
}

impl RestartBudget {
    /// What to do about a death at `now`: `healthy` is whether the incarnation had been
    /// publishing for `healthy_after_s` (see [`was_healthy`]). A crash-loop death that
    /// is restarted is counted in the window.
    pub fn on_death(&mut self, policy: &ServicePolicy, now: Instant, healthy: bool) -> Decision {
        if healthy {
            self.recent.clear();
            return Decision::Restart(Duration::ZERO);
        }
        let window = Duration::from_secs_f64(policy.window_s);
        while self
            .recent
            .front()
            .is_some_and(|t| now.saturating_duration_since(*t) > window)
        {
            self.recent.pop_front();
        }
        let n = u32::try_from(self.recent.len()).unwrap_or(u32::MAX);
        if n >= policy.max_restarts {
            return Decision::GiveUp;
        }
        let ms = policy
            .delay_ms
            .saturating_mul(1u64 << n.min(20))
            .min(policy.max_delay_ms);
        self.recent.push_back(now);
        Decision::Restart(Duration::from_millis(ms))
    }

    /// Crash-loop restarts in the window.
    pub fn crash_loop(&self) -> usize {
        self.recent.len()
    }
}

/// A service that first published at `first_output` and died at `now` was healthy when
/// it had been publishing for at least `healthy_after`.
pub fn was_healthy(first_output: Option<Instant>, now: Instant, healthy_after: Duration) -> bool {
    first_output.is_some_and(|t| now.saturating_duration_since(t) >= healthy_after)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dmloc_config::RestartPolicy;

    fn policy() -> ServicePolicy {
        ServicePolicy {
            restart: RestartPolicy::OnFailure,
            max_restarts: 3,
            window_s: 10.0,
            delay_ms: 200,
            max_delay_ms: 500,
            progress_deadline_s: 5.0,
            healthy_after_s: 3.0,
        }
    }

    fn ms(n: u64) -> Decision {
        Decision::Restart(Duration::from_millis(n))
    }

    #[test]
    fn a_crash_loop_backs_off_and_spends_the_budget_per_window() {
        let p = policy();
        let t0 = Instant::now();
        let mut b = RestartBudget::default();
        let at = |s: u64| t0 + Duration::from_secs(s);
        assert_eq!(b.on_death(&p, at(0), false), ms(200));
        assert_eq!(b.on_death(&p, at(1), false), ms(400));
        assert_eq!(b.on_death(&p, at(2), false), ms(500));
        // Budget spent inside the window...
        assert_eq!(b.on_death(&p, at(3), false), Decision::GiveUp);
        // ...and back once the first restarts leave it.
        assert_eq!(b.on_death(&p, at(12), false), ms(400));
        assert_eq!(b.crash_loop(), 2);
    }

    #[test]
    fn a_healthy_service_is_restarted_at_once_forever() {
        let p = policy();
        let t0 = Instant::now();
        let mut b = RestartBudget::default();
        // Two quick crashes, then a death after a healthy run: at once, backoff reset.
        assert_eq!(b.on_death(&p, t0, false), ms(200));
        assert_eq!(b.on_death(&p, t0 + Duration::from_secs(1), false), ms(400));
        assert_eq!(
            b.on_death(&p, t0 + Duration::from_secs(2), true),
            Decision::Restart(Duration::ZERO)
        );
        assert_eq!(b.crash_loop(), 0);
        // The next quick crash starts the backoff from the first delay.
        assert_eq!(b.on_death(&p, t0 + Duration::from_secs(3), false), ms(200));
        // A kill every 5 s of a service that comes up in well under 2 s never gives up,
        // however many there are inside one window.
        let mut b = RestartBudget::default();
        let mut t = t0;
        for _ in 0..1000 {
            let up = t + Duration::from_millis(300);
            t += Duration::from_secs(5);
            let healthy = was_healthy(Some(up), t, Duration::from_secs_f64(p.healthy_after_s));
            assert_eq!(
                b.on_death(&p, t, healthy),
                Decision::Restart(Duration::ZERO)
            );
        }
        // Even with no budget at all for crash loops.
        let none = ServicePolicy {
            max_restarts: 0,
            ..policy()
        };
        assert_eq!(
            b.on_death(&none, t, true),
            Decision::Restart(Duration::ZERO)
        );
        assert_eq!(b.on_death(&none, t, false), Decision::GiveUp);
    }

    #[test]
    fn healthy_means_publishing_for_long_enough() {
        let t0 = Instant::now();
        let after = Duration::from_secs(3);
        assert!(!was_healthy(None, t0 + Duration::from_secs(100), after));
        assert!(!was_healthy(Some(t0), t0 + Duration::from_secs(2), after));
        assert!(was_healthy(Some(t0), t0 + Duration::from_secs(3), after));
        // A clock oddity (output "after" the death) is not healthy and does not panic.
        assert!(!was_healthy(Some(t0 + Duration::from_secs(5)), t0, after));
    }
}
