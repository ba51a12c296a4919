//! `dmloc record --live ADDR`: the recording's channels served over the Foxglove WebSocket
//! protocol (`foxglove.websocket.v1`), so Foxglove connected to `ws://ADDR` shows the
//! running graph. Each viewer gets `serverInfo` and one `advertise` of every channel
//! (the recording's JSON schemas); it subscribes to what it shows, and receives each
//! message as a binary frame: opcode 1, its subscription id (u32 LE), the receive time
//! (u64 ns LE), the JSON payload. A viewer that falls behind loses messages, never the
//! recorder's time: each has a bounded queue.

use crate::record::{CHANNELS, schema};
use anyhow::{Context, Result};
use serde_json::{Value, json};
use std::collections::HashMap;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tracing::{info, warn};
use tungstenite::Message;
use tungstenite::handshake::server::{Request, Response};

/// The WebSocket subprotocol Foxglove speaks.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";

/// Messages a viewer may have queued before it starts losing them.
const QUEUE: usize = 256;

/// One message for the viewers: the channel (index into [`CHANNELS`]), when it arrived
/// (ns), and its JSON.
type Outgoing = (usize, u64, Arc<Vec<u8>>);

/// The viewers of a live recording.
pub struct Live {
    viewers: Arc<Mutex<Vec<SyncSender<Outgoing>>>>,
    addr: SocketAddr,
}

impl Live {
    /// Listens on `addr` and serves each viewer from its own thread.
    pub fn serve(addr: &str) -> Result<Self> {
        let listener = TcpListener::bind(addr).with_context(|| format!("--live {addr}"))?;
        let addr = listener.local_addr().context("the live address")?;
        let viewers: Arc<Mutex<Vec<SyncSender<Outgoing>>>> = Arc::default();
        let list = Arc::clone(&viewers);
        std::thread::Builder::new()
            .name("live-accept".into())
            .spawn(move || {
                for stream in listener.incoming().flatten() {
                    let (tx, rx) = sync_channel(QUEUE);
                    list.lock().unwrap_or_else(|p| p.into_inner()).push(tx);
                    let spawned = std::thread::Builder::new()
                        .name("live-viewer".into())
                        .spawn(move || {
                            if let Err(e) = viewer(stream, rx) {
                                info!("live viewer gone: {e:#}");
                            }
                        });
                    if let Err(e) = spawned {
                        warn!("live viewer not served: {e}");
                    }
                }
            })
            .context("starting the live listener")?;
        info!(%addr, "live: Foxglove WebSocket (foxglove.websocket.v1)");
        Ok(Self { viewers, addr })
    }

    /// Where it listens (the port the OS chose for `:0`).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Hands a message to every viewer; a full queue drops it for that viewer, a gone
    /// viewer is forgotten. The bytes are shared, not copied, between viewers.
    pub fn publish(&self, channel: usize, log_time_ns: u64, json: Vec<u8>) {
        let mut viewers = self.viewers.lock().unwrap_or_else(|p| p.into_inner());
        if viewers.is_empty() {
            return;
        }
        let msg = Arc::new(json);
        viewers.retain(
            |tx| match tx.try_send((channel, log_time_ns, Arc::clone(&msg))) {
                Ok(()) | Err(TrySendError::Full(_)) => true,
                Err(TrySendError::Disconnected(_)) => false,
            },
        );
    }
}

/// The advertisement of every channel: ids are indices into [`CHANNELS`].
pub fn advertise() -> Value {
    let channels: Vec<Value> = CHANNELS
        .iter()
        .enumerate()
        .map(|(id, (topic, name))| {
            json!({"id": id, "topic": topic, "encoding": "json", "schemaName": name,
                   "schema": schema(name).to_string(), "schemaEncoding": "jsonschema"})
        })
        .collect();
    json!({"op": "advertise", "channels": channels})
}

/// The binary frame of one message for subscription `subscription`.
pub fn message_frame(subscription: u32, log_time_ns: u64, json: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(13 + json.len());
    out.push(1);
    out.extend_from_slice(&subscription.to_le_bytes());
    out.extend_from_slice(&log_time_ns.to_le_bytes());
    out.extend_from_slice(json);
    out
}

/// One viewer: the handshake (answering with the subprotocol), the announcements, then
/// its subscriptions and our messages until either side goes.
fn viewer(stream: TcpStream, rx: Receiver<Outgoing>) -> Result<()> {
    stream
        .set_read_timeout(Some(Duration::from_millis(10)))
        .context("socket timeout")?;
    let mut ws = tungstenite::accept_hdr(stream, |req: &Request, mut resp: Response| {
        let offered = req
            .headers()
            .get("Sec-WebSocket-Protocol")
            .and_then(|v| v.to_str().ok())
            .is_some_and(|v| v.split(',').any(|p| p.trim() == SUBPROTOCOL));
        if offered {
            resp.headers_mut().insert(
                "Sec-WebSocket-Protocol",
                tungstenite::http::HeaderValue::from_static(SUBPROTOCOL),
            );
        }
        Ok(resp)
    })
    .map_err(|e| anyhow::anyhow!("WebSocket handshake: {e}"))?;
    let info = json!({"op": "serverInfo", "name": "dmloc", "capabilities": [],
                      "supportedEncodings": ["json"], "metadata": {}});
    ws.send(Message::text(info.to_string()))?;
    ws.send(Message::text(advertise().to_string()))?;
    // channel id → subscription id
    let mut subscribed: HashMap<usize, u32> = HashMap::new();
    loop {
        match ws.read() {
            Ok(Message::Text(t)) => on_request(t.as_str(), &mut subscribed),
            Ok(Message::Close(_)) => return Ok(()),
            Ok(_) => {}
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(e) => return Err(e.into()),
        }
        match rx.recv_timeout(Duration::from_millis(10)) {
            Ok((channel, t, json)) => {
                if let Some(&sub) = subscribed.get(&channel) {
                    ws.send(Message::binary(message_frame(sub, t, &json)))?;
                }
                // Whatever else is queued, without waiting.
                while let Ok((channel, t, json)) = rx.try_recv() {
                    if let Some(&sub) = subscribed.get(&channel) {
                        ws.send(Message::binary(message_frame(sub, t, &json)))?;
                    }
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return Ok(()),
        }
    }
}

/// A viewer's `subscribe` / `unsubscribe`; anything else is ignored.
fn on_request(text: &str, subscribed: &mut HashMap<usize, u32>) {
    let Ok(req) = serde_json::from_str::<Value>(text) else {
        return;
    };
    match req["op"].as_str() {
        Some("subscribe") => {
            for s in req["subscriptions"].as_array().into_iter().flatten() {
                if let (Some(id), Some(ch)) = (s["id"].as_u64(), s["channelId"].as_u64())
                    && (ch as usize) < CHANNELS.len()
                    && let Ok(id) = u32::try_from(id)
                {
                    subscribed.insert(ch as usize, id);
                }
            }
        }
        Some("unsubscribe") => {
            for id in req["subscriptionIds"].as_array().into_iter().flatten() {
                subscribed.retain(|_, s| Some(u64::from(*s)) != id.as_u64());
            }
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subscriptions_map_channels_and_frames_carry_the_subscription() {
        let mut subs = HashMap::new();
        on_request(
            r#"{"op":"subscribe","subscriptions":[{"id":7,"channelId":3},{"id":8,"channelId":99}]}"#,
            &mut subs,
        );
        assert_eq!(
            subs,
            HashMap::from([(3, 7)]),
            "unknown channels are ignored"
        );
        on_request(r#"{"op":"unsubscribe","subscriptionIds":[7]}"#, &mut subs);
        assert!(subs.is_empty());
        let f = message_frame(7, 0x0102, b"{}");
        assert_eq!(f, [1, 7, 0, 0, 0, 2, 1, 0, 0, 0, 0, 0, 0, b'{', b'}']);
        let ad = advertise();
        assert_eq!(ad["channels"].as_array().unwrap().len(), CHANNELS.len());
        assert_eq!(ad["channels"][3]["topic"], "/pose");
    }
}
