//! Sliding-window rate limits (requests or tokens per minute).

use std::collections::VecDeque;
use std::time::Duration;

use tokio::sync::Mutex;
use tokio::time::Instant;

/// Admits at most `capacity` units of cost per `window`, waiting when full.
#[derive(Debug)]
pub struct WindowLimiter {
    capacity: u64,
    window: Duration,
    used: Mutex<VecDeque<(Instant, u64)>>,
}

impl WindowLimiter {
    /// A limiter of `capacity` per `window`.
    pub fn new(capacity: u64, window: Duration) -> Self {
        Self {
            capacity: capacity.max(1),
            window,
            used: Mutex::new(VecDeque::new()),
        }
    }

    /// A per-minute limiter.
    pub fn per_minute(capacity: u64) -> Self {
        Self::new(capacity, Duration::from_secs(60))
    }

    /// Waits until `cost` fits in the window, then books it. A cost above the capacity
    /// is booked as the whole capacity (it waits for an empty window instead of forever).
    pub async fn acquire(&self, cost: u64) {
        let cost = cost.min(self.capacity);
        loop {
            let wait = {
                let mut q = self.used.lock().await;
                let now = Instant::now();
                while q
                    .front()
                    .is_some_and(|(t, _)| now.duration_since(*t) >= self.window)
                {
                    q.pop_front();
                }
                let sum: u64 = q.iter().map(|(_, c)| c).sum();
                if sum + cost <= self.capacity {
                    q.push_back((now, cost));
                    return;
                }
                match q.front() {
                    Some((t, _)) => (*t + self.window).saturating_duration_since(now),
                    None => Duration::ZERO,
                }
            };
            tokio::time::sleep(wait.max(Duration::from_millis(1))).await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(start_paused = true)]
    async fn third_request_waits_for_the_window() {
        let l = WindowLimiter::new(2, Duration::from_secs(10));
        let t0 = Instant::now();
        l.acquire(1).await;
        l.acquire(1).await;
        assert!(t0.elapsed() < Duration::from_secs(1));
        l.acquire(1).await;
        assert!(t0.elapsed() >= Duration::from_secs(10));
    }
}
