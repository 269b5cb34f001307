//! Parameter changes from zenoh, forwarded through the plant's live-tuning channel
//! (rt-core's `runtime::tuning`, the same one `steerplant set` uses).
//!
//! [`TuningClient::submit`] waits for the plant's acknowledgement; the gateway must never wait
//! (its driver-command fade runs on its clock), so the submits happen on a thread of their own
//! that takes requests from a channel and hands results back.

use crate::codec::{ParamChangeV1, ParamResultV1};
use rt_core::config::PlantConfig;
use rt_core::runtime::tuning::{
    source, validate_changes, ParamChange, TuningAck, TuningClient, TuningError,
};
use std::sync::mpsc::{self, Receiver, Sender};
use std::thread::JoinHandle;
use std::time::Duration;

/// How long a submit waits for the plant's answer (the EPAS takes a request at its next tick).
const ACK_TIMEOUT: Duration = Duration::from_millis(500);

/// A checked request, numbered by the gateway.
struct Request {
    id: u64,
    changes: Vec<ParamChange>,
}

/// The forwarding thread and its two channels.
pub struct TuningForwarder {
    requests: Option<Sender<Request>>,
    results: Receiver<ParamResultV1>,
    thread: Option<JoinHandle<()>>,
    config: PlantConfig,
    next_id: u64,
}

impl TuningForwarder {
    /// Starts the thread for the plant on `bus_prefix`; it connects at the first request (the
    /// plant may not run yet when the gateway starts).
    pub fn start(bus_prefix: &str, config: PlantConfig) -> std::io::Result<Self> {
        let (req_tx, req_rx) = mpsc::channel::<Request>();
        let (res_tx, res_rx) = mpsc::channel();
        let prefix = bus_prefix.to_string();
        let thread = std::thread::Builder::new()
            .name("zenoh-tuning".into())
            .spawn(move || forward(&prefix, &req_rx, &res_tx))?;
        Ok(Self {
            requests: Some(req_tx),
            results: res_rx,
            thread: Some(thread),
            config,
            next_id: 0,
        })
    }

    /// Checks a change that arrived on `key` against the configuration's ranges and queues it.
    /// Returns the request id, or why it was refused at once.
    pub fn submit(&mut self, key: &str, payload: &[u8]) -> Result<u64, String> {
        let changes = ParamChangeV1::decode(key, payload).map_err(|e| e.to_string())?;
        validate_changes(&self.config, &changes).map_err(|e| format!("{key}: {e}"))?;
        self.next_id += 1;
        let id = self.next_id;
        let sent = self
            .requests
            .as_ref()
            .is_some_and(|r| r.send(Request { id, changes }).is_ok());
        if sent {
            Ok(id)
        } else {
            Err(format!("{key}: the tuning thread is gone"))
        }
    }

    /// A result that came back, if any.
    pub fn try_result(&self) -> Option<ParamResultV1> {
        self.results.try_recv().ok()
    }
}

impl Drop for TuningForwarder {
    fn drop(&mut self) {
        // Closing the channel ends the thread after the request in flight.
        self.requests = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Connects at the first request (the plant runs by then), then submits.
fn submit(
    client: &mut Option<TuningClient>,
    prefix: &str,
    node: &str,
    changes: &[ParamChange],
) -> Result<TuningAck, TuningError> {
    if client.is_none() {
        *client = Some(TuningClient::connect(prefix, node, source::ZENOH)?);
    }
    client.as_mut().map_or_else(
        || Err(TuningError::NoPlant(prefix.into())),
        |c| c.submit(changes, ACK_TIMEOUT),
    )
}

fn forward(prefix: &str, requests: &Receiver<Request>, results: &Sender<ParamResultV1>) {
    let node = format!("{}-zenoh-tuning", prefix.replace('/', "-"));
    let mut client: Option<TuningClient> = None;
    for r in requests.iter() {
        let outcome = submit(&mut client, prefix, &node, &r.changes);
        let result = match outcome {
            Ok(ack) => ParamResultV1::applied(r.id, &ack),
            Err(e) => ParamResultV1::refused(r.id, e.to_string()),
        };
        if results.send(result).is_err() {
            return;
        }
    }
}
