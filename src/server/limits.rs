//! The service's limits and the gates that enforce its concurrency bounds.
//!
//! A [`Gate`] admits at most `running + queue` requests of one kind: `running` of them
//! work at once, the rest wait their turn, and one more is refused at the door with
//! 503 instead of joining an unbounded queue. CPU-bound work runs on the blocking
//! pool, off the async executor, while it holds a running permit.

use std::sync::Arc;
use std::time::Duration;

use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use super::error::ApiError;

/// Every bound the service enforces, with safe defaults.
#[derive(Clone, Debug, PartialEq)]
pub struct Limits {
    /// Largest request body in bytes (413 above).
    pub max_body_bytes: usize,
    /// Most bytes of request bodies held at once, queued or at work (503 above).
    pub max_held_bytes: usize,
    /// Most triangles in one uploaded mesh or one scene (413 above).
    pub max_triangles: usize,
    /// Most vertices in one uploaded mesh or one scene (413 above).
    pub max_vertices: usize,
    /// Most pixels (`width × height`) in one render (413 above).
    pub max_pixels: u64,
    /// Wall-clock budget of one render; the renderer stops at it (503).
    pub render_timeout: Duration,
    /// Renders working at once.
    pub max_renders: usize,
    /// Threads the renders share (a pool of their own, so that renders cannot take
    /// every core from the fits).
    pub render_threads: usize,
    /// Renders waiting for a slot before more are refused with 503.
    pub render_queue: usize,
    /// Fits working at once.
    pub max_fits: usize,
    /// Fits waiting for a slot before more are refused with 503.
    pub fit_queue: usize,
    /// Budget of a whole request, queueing included (503 after it).
    pub request_timeout: Duration,
    /// Time a client has to send a request's headers, from the first byte it sends (or
    /// from the end of the previous request on a kept-alive connection); the connection
    /// is closed after it.
    pub header_timeout: Duration,
    /// Time a client has to send a request's body once its headers are in (408 after it).
    pub body_timeout: Duration,
    /// Connections served at once; more wait in the listen backlog. Keep it below the
    /// process's file-descriptor limit (`ulimit -n`), so that the server can always open
    /// what it needs.
    pub max_connections: usize,
}

impl Default for Limits {
    fn default() -> Limits {
        let cpus = std::thread::available_parallelism().map_or(2, |n| n.get());
        Limits {
            max_body_bytes: 32 << 20,
            max_held_bytes: 256 << 20,
            max_triangles: 2_000_000,
            max_vertices: 2_000_000,
            max_pixels: 4096 * 4096,
            render_timeout: Duration::from_secs(10),
            max_renders: cpus.div_ceil(2).max(1),
            render_threads: cpus.div_ceil(2).max(1),
            render_queue: 8,
            max_fits: cpus,
            fit_queue: 256,
            request_timeout: Duration::from_secs(30),
            header_timeout: Duration::from_secs(10),
            body_timeout: Duration::from_secs(20),
            max_connections: 512,
        }
    }
}

/// A bounded admission gate: a fixed number of running slots and a bounded queue.
#[derive(Clone, Debug)]
pub struct Gate {
    what: &'static str,
    capacity: usize,
    slots: usize,
    admitted: Arc<Semaphore>,
    running: Arc<Semaphore>,
}

/// Proof of admission through a [`Gate`]: the request holds a place in the queue.
#[derive(Debug)]
pub struct Ticket {
    _admitted: OwnedSemaphorePermit,
    running: Arc<Semaphore>,
}

/// A running slot, held while the work runs.
#[derive(Debug)]
pub struct Slot {
    _running: OwnedSemaphorePermit,
}

impl Gate {
    /// A gate letting `running` requests work at once and `queue` more wait.
    /// `what` names the work in the 503 message.
    pub fn new(what: &'static str, running: usize, queue: usize) -> Gate {
        let running = running.clamp(1, Semaphore::MAX_PERMITS);
        let capacity = running.saturating_add(queue).min(Semaphore::MAX_PERMITS);
        Gate {
            what,
            capacity,
            slots: running,
            admitted: Arc::new(Semaphore::new(capacity)),
            running: Arc::new(Semaphore::new(running)),
        }
    }

    /// Admits a request, or refuses it at once with 503 when the queue is full.
    pub fn admit(&self) -> Result<Ticket, ApiError> {
        let admitted = self.admitted.clone().try_acquire_owned().map_err(|_| {
            ApiError::unavailable(format!("too many {} in progress; retry shortly", self.what))
        })?;
        Ok(Ticket {
            _admitted: admitted,
            running: self.running.clone(),
        })
    }

    /// Requests admitted now (running and waiting).
    pub fn in_flight(&self) -> usize {
        self.capacity - self.admitted.available_permits()
    }

    /// Requests holding a running slot now.
    pub fn running(&self) -> usize {
        self.slots - self.running.available_permits()
    }
}

impl Ticket {
    /// Waits for a running slot (the queue is bounded by the gate, the wait by the
    /// request timeout).
    pub async fn run(self) -> Result<(Slot, Ticket), ApiError> {
        let running = self
            .running
            .clone()
            .acquire_owned()
            .await
            .map_err(|_| ApiError::unavailable("the server is shutting down"))?;
        Ok((Slot { _running: running }, self))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn refuses_beyond_running_plus_queue() {
        let gate = Gate::new("renders", 1, 1);
        let a = gate.admit().unwrap();
        let b = gate.admit().unwrap();
        let refused = gate.admit().unwrap_err();
        assert_eq!(
            refused.status(),
            axum::http::StatusCode::SERVICE_UNAVAILABLE
        );
        assert!(refused.message().contains("renders"));
        assert_eq!(gate.in_flight(), 2);
        drop(b);
        let c = gate.admit().unwrap();
        drop((a, c));
    }

    #[tokio::test]
    async fn running_slots_are_bounded() {
        let gate = Gate::new("fits", 1, 4);
        let (slot, _t1) = gate.admit().unwrap().run().await.unwrap();
        assert_eq!(gate.running(), 1);
        let second = gate.admit().unwrap().run();
        let waited = tokio::time::timeout(Duration::from_millis(20), second).await;
        assert!(
            waited.is_err(),
            "a second slot was granted while the first is held"
        );
        drop(slot);
        assert_eq!(gate.running(), 0);
        let third = gate.admit().unwrap().run();
        let got = tokio::time::timeout(Duration::from_millis(200), third).await;
        assert!(got.is_ok_and(|r| r.is_ok()));
    }
}
