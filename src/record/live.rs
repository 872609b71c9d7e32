//! The live view: a run's (or an evolution's) messages, the same bytes the file gets, served
//! while they are written over the Foxglove WebSocket protocol (`foxglove.websocket.v1`, the
//! `foxglove` crate's server), and the pacing that holds the simulation to a multiple of real
//! time.
//!
//! Neither changes what is recorded: the server only sees the messages the writer thread is
//! already writing, and the pacer only decides *when* the next step runs, never what it
//! computes (ARCHITECTURE.md, "Live view"). The wall clock is read here and nowhere else.

use crate::math::Bounded;
use std::net::{IpAddr, SocketAddr};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServer, WebSocketServerHandle};

use crate::error::{Error, Result};

/// The server's per-client queue: a client that falls this many messages behind loses the
/// oldest ones (the server drops them), so a slow client costs bounded memory and never slows
/// the run.
pub(crate) const CLIENT_BACKLOG_MESSAGES: usize = 4096;

/// One channel as the file declares it, for the server to advertise.
#[derive(Debug, Clone)]
pub struct ChannelInfo {
    /// The file's channel id.
    pub id: u16,
    /// Its topic.
    pub topic: String,
    /// Its schema's name.
    pub schema_name: String,
    /// Its schema's encoding (`protobuf`).
    pub schema_encoding: String,
    /// Its schema's bytes (a FileDescriptorSet; borrowed when static, as mm's are).
    pub schema_data: std::borrow::Cow<'static, [u8]>,
}

/// Parses `HOST:PORT`, `:PORT` or `PORT`; the host defaults to 127.0.0.1, so nothing is served
/// beyond this machine unless the user names an address.
pub fn parse_address(text: &str) -> std::result::Result<SocketAddr, String> {
    let loopback = IpAddr::from([127, 0, 0, 1]);
    let port = |p: &str| {
        p.parse::<u16>()
            .map_err(|_| format!("`{text}` is not an address: the port must be 0 to 65535"))
    };
    if let Some(p) = text.strip_prefix(':') {
        return Ok(SocketAddr::new(loopback, port(p)?));
    }
    if !text.contains(':') {
        return Ok(SocketAddr::new(loopback, port(text)?));
    }
    text.parse::<SocketAddr>()
        .map_err(|_| format!("`{text}` is not an address: give HOST:PORT, :PORT or PORT"))
}

/// Notes that some client subscribed to something, for [`LiveServer::wait_for_subscriber`].
#[derive(Default)]
struct Subscribed(AtomicBool);

impl ServerListener for Subscribed {
    fn on_subscribe(&self, _client: Client, _channel: ChannelView) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// A running server with the run's channels.
pub struct LiveServer {
    context: Arc<Context>,
    subscribed: Arc<Subscribed>,
    handle: Option<WebSocketServerHandle>,
    address: SocketAddr,
    /// Indexed by the file's channel id; set once, when the file's channels are known.
    channels: OnceLock<Vec<Option<Arc<RawChannel>>>>,
}

impl std::fmt::Debug for LiveServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveServer")
            .field("address", &self.address)
            .finish()
    }
}

impl LiveServer {
    /// Binds and starts serving (before anything is written, so a bad address costs nothing).
    /// `what` names the option in errors.
    pub fn start(address: SocketAddr, what: &str) -> Result<LiveServer> {
        let context = Context::new();
        let subscribed = Arc::new(Subscribed::default());
        let handle = WebSocketServer::new()
            .listener(subscribed.clone())
            .name(format!("mm {}", env!("CARGO_PKG_VERSION")))
            .bind(address.ip().to_string(), address.port())
            .message_backlog_size(CLIENT_BACKLOG_MESSAGES)
            .context(&context)
            .start_blocking()
            .map_err(|e| {
                Error::invalid(
                    Path::new(&address.to_string()),
                    what,
                    format!("cannot serve: {e}"),
                )
            })?;
        let address = SocketAddr::new(address.ip(), handle.port());
        Ok(LiveServer {
            context,
            subscribed,
            handle: Some(handle),
            address,
            channels: OnceLock::new(),
        })
    }

    /// Where clients connect (the port the system chose, if 0 was asked for).
    pub fn address(&self) -> SocketAddr {
        self.address
    }

    /// The URL a Foxglove or Lichtblick user opens.
    pub fn url(&self) -> String {
        format!("ws://{}", self.address)
    }

    /// Advertises the file's channels to clients (once: a server serves one file).
    pub fn advertise(&self, channels: &[ChannelInfo]) -> std::result::Result<(), String> {
        let mut by_id: Vec<Option<Arc<RawChannel>>> = Vec::new();
        for c in channels {
            let channel = self
                .context
                .channel_builder(c.topic.clone())
                .message_encoding("protobuf")
                .schema(Schema::new(
                    c.schema_name.clone(),
                    c.schema_encoding.clone(),
                    c.schema_data.clone(),
                ))
                .build_raw()
                .map_err(|e| format!("cannot serve {}: {e}", c.topic))?;
            let i = usize::from(c.id);
            if by_id.len() <= i {
                by_id.resize(i + 1, None);
            }
            by_id[i] = Some(channel);
        }
        self.channels
            .set(by_id)
            .map_err(|_| "the live server already serves a file".to_string())
    }

    /// Sends one message to the clients subscribed to its channel (nothing when none is).
    pub fn log(&self, channel_id: u16, log_time_nanos: u64, data: &[u8]) {
        let channels = self.channels.get().map_or(&[][..], Vec::as_slice);
        if let Some(Some(channel)) = channels.get(usize::from(channel_id)) {
            channel.log_with_meta(
                data,
                PartialMetadata {
                    log_time: Some(log_time_nanos),
                },
            );
        }
    }

    /// Blocks until a client has subscribed to a channel, or `stop` is set (Ctrl-C); returns
    /// whether a client did. For runs that would be over before anyone could look.
    pub fn wait_for_subscriber(&self, stop: Option<&AtomicBool>) -> bool {
        loop {
            if self.subscribed.0.load(Ordering::Relaxed) {
                return true;
            }
            if stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
                return false;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Clients connected now.
    pub fn clients(&self) -> usize {
        self.handle.as_ref().map_or(0, |h| h.client_count())
    }

    /// Closes every connection and stops serving (also when dropped).
    pub fn stop(mut self) {
        self.shut_down();
    }

    fn shut_down(&mut self) {
        if let Some(handle) = self.handle.take() {
            handle.stop().wait_blocking();
        }
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        self.shut_down();
    }
}

/// How close to its pace a run kept.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PaceReport {
    /// The speed asked for (simulated seconds per wall second).
    pub speed: f64,
    /// Coordinator ticks paced.
    pub ticks: u64,
    /// Mean of how late each tick started after its due time.
    pub mean_lateness_s: f64,
    /// The latest any tick started.
    pub max_lateness_s: f64,
}

/// Holds a run to `speed` × real time: tick k (at simulated time t) is due at start + t / speed.
#[derive(Debug)]
pub(crate) struct Pacer {
    speed: f64,
    start: Option<Instant>,
    report: PaceReport,
    lateness_sum_s: f64,
}

impl Pacer {
    /// A pacer for `speed` > 0.
    pub fn new(speed: f64) -> Pacer {
        Pacer {
            speed,
            start: None,
            report: PaceReport {
                speed,
                ..PaceReport::default()
            },
            lateness_sum_s: 0.0,
        }
    }

    /// Waits until simulated time `time_nanos` is due, and notes how late it is.
    pub(crate) fn wait_until(&mut self, time_nanos: u64) {
        let start = *self.start.get_or_insert_with(Instant::now);
        let due = start + Duration::from_secs_f64(time_nanos as f64 * 1e-9 / self.speed);
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
        let late = Instant::now().saturating_duration_since(due).as_secs_f64();
        self.report.ticks += 1;
        self.lateness_sum_s += late;
        self.report.max_lateness_s = self.report.max_lateness_s.at_least(late);
    }

    /// The lateness so far.
    pub fn report(&self) -> PaceReport {
        PaceReport {
            mean_lateness_s: self.lateness_sum_s / self.report.ticks.max(1) as f64,
            ..self.report
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_default_to_loopback_and_bad_ones_are_named() {
        assert_eq!(parse_address("8765").unwrap(), "127.0.0.1:8765".parse().unwrap());
        assert_eq!(parse_address(":0").unwrap(), "127.0.0.1:0".parse().unwrap());
        assert_eq!(
            parse_address("0.0.0.0:9000").unwrap(),
            "0.0.0.0:9000".parse().unwrap()
        );
        assert_eq!(
            parse_address("[::1]:9000").unwrap(),
            "[::1]:9000".parse().unwrap()
        );
        for bad in ["", "70000", "host:1", "1.2.3.4:x", ":"] {
            let e = parse_address(bad).unwrap_err();
            assert!(e.contains(&format!("`{bad}`")), "{e}");
        }
    }

    #[test]
    fn the_pacer_is_never_early() {
        // 50 ticks of 20 ms simulated at 10x: 0.1 s of wall time at the least.
        let mut p = Pacer::new(10.0);
        let t0 = Instant::now();
        for k in 0..=50u64 {
            p.wait_until(k * 20_000_000);
        }
        assert!(t0.elapsed() >= Duration::from_millis(100));
        let r = p.report();
        assert_eq!(r.ticks, 51);
        assert!(r.mean_lateness_s >= 0.0 && r.max_lateness_s >= r.mean_lateness_s);
    }
}
