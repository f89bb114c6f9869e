//! The gateway's compiled live path, run by `ifi-gateway serve --engine compiled`: it reads
//! the serial device, decodes with the crate's `StreamDecoder` and owns the gateway's only
//! Zenoh session (frames, raw packets, health, map, the liveliness token and the queryable),
//! so clients pinning the gateway see one session. The Python gateway opens and configures
//! the port, composes health and writes recordings; the two speak in lines:
//!
//! - stdin: the Zenoh config as one line of JSON, `{"file": PATH|null, "set": {KEY: JSON}}`
//!   (the gateway's config file, then each key the gateway sets over it), then commands:
//!   `put <key> <hex>` (publish
//!   and keep for queries: health, map), `open` (open the device again after a reconnect).
//! - The device: read with the tty's VMIN following the decoder's `bytes_wanted`.
//! - stdout: one JSON object a line: `{"zenoh": "open"|"connecting", "error": ...}`,
//!   `{"fatal": reason}` for a session that can never open, `{"lost": reason}` when a read
//!   fails, and once a second a batch (twice with `--reads`, as the recording is flushed with
//!   each): how many bytes were read, the reads themselves with `--reads` (for recording), the
//!   decoder's events (for the log) and its counters (for health, which the gateway composes
//!   as a batch arrives: one wake-up a second for both).
//!
//! ```text
//! ifi-gateway-live --device PATH --prefix P --name N [--source auto|rc|oi] [--confirm]
//!     [--battery-scale VOLTS] [--first-seq N] [--reads]
//! ```

use std::collections::HashMap;
use std::io::{BufRead, Read, Write};
use std::process::ExitCode;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use ifi_client::decode::bytes_to_hex;
use ifi_client::messages::RawPacket;
use ifi_client::{keys, Event, Message, Mode, StreamDecoder};
use serde_json::{json, Value};
use tokio::io::unix::AsyncFd;
use tokio::io::Interest;
use zenoh::bytes::ZBytes;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;
use zenoh_ext::{AdvancedPublisher, AdvancedPublisherBuilderExt, CacheConfig};

const USAGE: &str = "usage: ifi-gateway-live --device PATH --prefix P --name N \
[--source auto|rc|oi] [--confirm] [--battery-scale VOLTS] [--first-seq N] [--reads] \
< CONFIG-AND-COMMANDS";
const BATCH_EVERY: Duration = Duration::from_secs(1);
/// A recording is flushed with each batch: as often as the Python engine flushes it.
const BATCH_EVERY_RECORDING: Duration = Duration::from_millis(500);
/// Keys a gateway publishes: 5 a team, health, map; bounded by the 4096 teams.
const MAX_KEYS: usize = 4096 * 6 + 8;

struct Options {
    device: String,
    prefix: String,
    name: String,
    mode: Mode,
    confirm: bool,
    battery_scale: f64,
    first_seq: u64,
    /// Report every read (the gateway records them); without, only how many bytes.
    reads: bool,
}

fn parse_args() -> Result<Options, String> {
    let mut args = std::env::args().skip(1);
    let (mut device, mut prefix, mut name) = (None, None, None);
    let (mut mode, mut confirm, mut battery_scale) = (Mode::Auto, false, None);
    let mut first_seq = 0;
    let mut reads = false;
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or(format!("{a} needs a value"));
        match a.as_str() {
            "--device" => device = Some(value()?),
            "--prefix" => prefix = Some(value()?),
            "--name" => name = Some(value()?),
            "--source" => {
                mode = match value()?.as_str() {
                    "auto" => Mode::Auto,
                    "rc" => Mode::Rc,
                    "oi" => Mode::Oi,
                    other => return Err(format!("--source must be auto, rc or oi, not {other}")),
                }
            }
            "--confirm" => confirm = true,
            "--reads" => reads = true,
            "--first-seq" => {
                let v = value()?;
                first_seq = v.parse().map_err(|_| format!("bad --first-seq {v}"))?;
            }
            "--battery-scale" => {
                let v = value()?;
                battery_scale = Some(v.parse::<f64>().map_err(|_| format!("bad volts {v}"))?);
            }
            other => return Err(format!("unrecognized argument {other}")),
        }
    }
    Ok(Options {
        device: device.ok_or("--device is required")?,
        prefix: prefix.ok_or("--prefix is required")?,
        name: name.ok_or("--name is required")?,
        mode,
        confirm,
        battery_scale: battery_scale.unwrap_or(ifi_client::messages::DEFAULT_BATTERY_SCALE),
        first_seq,
        reads,
    })
}

/// One line of JSON to the gateway; a closed stdout means the gateway is gone.
fn say(out: &Mutex<std::io::Stdout>, value: &Value) {
    let mut out = out.lock().unwrap_or_else(|e| e.into_inner());
    if writeln!(out, "{value}").and_then(|_| out.flush()).is_err() {
        std::process::exit(0);
    }
}

/// The last line: said and exited holding stdout, so no other line is cut short.
fn say_and_exit(out: &Mutex<std::io::Stdout>, value: &Value, code: i32) -> ! {
    let mut out = out.lock().unwrap_or_else(|e| e.into_inner());
    let _ = writeln!(out, "{value}").and_then(|_| out.flush());
    std::process::exit(code);
}

/// The session's side: publishers per key, the latest payload of each key for queries
/// (shared with what was put, not copied).
struct Zenoh {
    session: Mutex<Option<zenoh::Session>>,
    pubs: Mutex<HashMap<String, Arc<AdvancedPublisher<'static>>>>,
    latest: Arc<Mutex<HashMap<String, ZBytes>>>,
    published: AtomicU64,
}

impl Zenoh {
    fn put(&self, key: &str, payload: impl Into<ZBytes>) {
        let payload = payload.into();
        let mut latest = self.latest.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(kept) = latest.get_mut(key) {
            *kept = payload.clone();
        } else if latest.len() >= MAX_KEYS {
            return; // more keys than a gateway has: refuse rather than grow
        } else {
            latest.insert(key.to_string(), payload.clone());
        }
        drop(latest);
        let Some(publisher) = self.publisher(key) else {
            return; // published when the session opens
        };
        if publisher.put(payload).wait().is_ok() {
            self.published.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// The key's publisher, declared on first use with no lock held. A declaration may wait
    /// for room in a full link queue; `block_in_place` lets the TX runtime's thread, which
    /// the reader shares and which empties that queue, go on meanwhile. Frames and raw
    /// packets go at the live priority, health and the map below it.
    fn publisher(&self, key: &str) -> Option<Arc<AdvancedPublisher<'static>>> {
        if let Some(p) = self.pubs.lock().unwrap_or_else(|e| e.into_inner()).get(key) {
            return Some(p.clone());
        }
        let session = self
            .session
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()?;
        let live = !key.ends_with("/health") && !key.ends_with("/map");
        let declared = tokio::task::block_in_place(|| {
            session
                .declare_publisher(key.to_string())
                .encoding("application/msgpack")
                .congestion_control(CongestionControl::Drop)
                .priority(if live {
                    Priority::InteractiveHigh
                } else {
                    Priority::Data
                })
                .cache(CacheConfig::default().max_samples(1))
                .publisher_detection()
                .wait()
        })
        .ok()?;
        let mut pubs = self.pubs.lock().unwrap_or_else(|e| e.into_inner());
        // Another thread may have declared it meanwhile: keep one.
        Some(
            pubs.entry(key.to_string())
                .or_insert(Arc::new(declared))
                .clone(),
        )
    }

    /// Open until it works (a client whose router is down retries), then declare the token
    /// and the queryable and publish what was decoded meanwhile.
    fn open(&self, config: zenoh::Config, opts: &Options, out: &Mutex<std::io::Stdout>) {
        let mut delay = Duration::from_millis(100);
        let mut said = String::new();
        // Only a client retries: a peer or router retries its connects itself, so its open
        // fails only for a listener it cannot bind, which no retry mends.
        let client = config.get_json("mode").is_ok_and(|m| m.contains("client"));
        let session = loop {
            match zenoh::open(config.clone()).wait() {
                Ok(s) => break s,
                Err(e) if !client => say_and_exit(out, &json!({"fatal": e.to_string()}), 1),
                Err(e) => {
                    let text = e.to_string();
                    if text != said {
                        say(out, &json!({"zenoh": "connecting", "error": text}));
                        said = text;
                    }
                    std::thread::sleep(delay);
                    delay = (delay * 2).min(Duration::from_secs(1));
                }
            }
        };
        let token = session
            .liveliness()
            .declare_token(keys::token_key(&opts.prefix, &opts.name))
            .wait();
        let latest = self.latest.clone();
        let queryable = session
            .declare_queryable(format!("{}/**", opts.prefix))
            .callback(move |query| {
                // The matching entries, taken under the lock; replied to without it.
                let matching: Vec<_> = latest
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .iter()
                    .filter_map(|(key, payload)| {
                        let k = zenoh::key_expr::KeyExpr::try_from(key.clone()).ok()?;
                        query
                            .key_expr()
                            .intersects(&k)
                            .then(|| (k, payload.clone()))
                    })
                    .collect();
                for (k, payload) in matching {
                    let _ = query
                        .reply(k, payload)
                        .encoding("application/msgpack")
                        .wait();
                }
            })
            .wait();
        if let (Ok(token), Ok(queryable)) = (token, queryable) {
            // Both live as long as the session: the process's lifetime.
            std::mem::forget(token);
            std::mem::forget(queryable);
        }
        *self.session.lock().unwrap_or_else(|e| e.into_inner()) = Some(session);
        say(out, &json!({"zenoh": "open"}));
        let waiting = self
            .latest
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        for (key, payload) in waiting {
            self.put(&key, payload);
        }
    }
}

/// What the reader collects between batches.
#[derive(Default)]
struct Batch {
    read_bytes: usize,
    reads: Vec<Value>,
    events: Vec<Value>,
}

fn event_json(event: &Event) -> Option<Value> {
    Some(match event {
        Event::SyncAcquired { team, packets } => {
            json!({"event": "SyncAcquired", "team": team, "packets": packets})
        }
        Event::TeamChanged { old, new } => json!({"event": "TeamChanged", "old": old, "new": new}),
        Event::SourceDetected(s) => json!({"event": "SourceDetected", "source": source_name(*s)}),
        Event::SourceChanged { old, new, offset } => json!({"event": "SourceChanged",
            "old": source_name(*old), "new": source_name(*new), "offset": offset}),
        Event::PhaseUndecided { offset, rivals } => json!({"event": "PhaseUndecided",
            "offset": offset, "rivals": rivals}),
        _ => return None,
    })
}

fn source_name(s: ifi_client::Source) -> &'static str {
    match s {
        ifi_client::Source::Rc => "rc",
        ifi_client::Source::Oi => "oi",
    }
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

fn main() -> ExitCode {
    let opts = match parse_args() {
        Ok(o) => o,
        Err(e) => {
            eprintln!("ifi-gateway-live: error: {e}\n{USAGE}");
            return ExitCode::from(2);
        }
    };
    let mut stdin = std::io::stdin().lock();
    let mut line = String::new();
    if stdin.read_line(&mut line).is_err() {
        return ExitCode::from(2);
    }
    let opts = Arc::new(opts);
    let out = Arc::new(Mutex::new(std::io::stdout()));
    // Said as fatal, so the gateway stops with it rather than starting the engine again.
    let config = match read_config(line.trim()) {
        Ok(c) => c,
        Err(e) => say_and_exit(
            &out,
            &json!({ "fatal": format!("the Zenoh config: {e}") }),
            1,
        ),
    };
    if let Some(feature) = missing_feature(&config) {
        let why = format!(
            "this ifi-gateway-live was built without {feature}, which the Zenoh config uses: \
             build it with `cargo build --release --bin ifi-gateway-live --features tls,usrpwd` \
             in clients/rust"
        );
        say_and_exit(&out, &json!({ "fatal": why }), 1);
    }
    let zenoh = Arc::new(Zenoh {
        session: Mutex::new(None),
        pubs: Mutex::new(HashMap::new()),
        latest: Arc::default(),
        published: AtomicU64::new(0),
    });
    {
        let (zenoh, opts, out) = (zenoh.clone(), opts.clone(), out.clone());
        std::thread::spawn(move || zenoh.open(config, &opts, &out));
    }
    let batch = Arc::new(Mutex::new(Batch::default()));
    let mut decoder = StreamDecoder::new(opts.mode)
        .with_battery_scale(opts.battery_scale)
        .with_confirm(opts.confirm);
    decoder.next_seq = opts.first_seq; // an engine started again goes on counting
    let decoder = Arc::new(Mutex::new(decoder));
    let (open_tx, open_rx) = std::sync::mpsc::channel::<()>();
    {
        let (zenoh, opts, out, batch, decoder) = (
            zenoh.clone(),
            opts.clone(),
            out.clone(),
            batch.clone(),
            decoder.clone(),
        );
        std::thread::spawn(move || loop {
            let reader = zenoh_runtime::ZRuntime::TX.spawn(read_device(
                opts.clone(),
                zenoh.clone(),
                decoder.clone(),
                batch.clone(),
            ));
            let why = zenoh_runtime::ZRuntime::TX
                .block_on(reader)
                .unwrap_or_else(|e| format!("the reader failed: {e}"));
            say(&out, &json!({ "lost": why }));
            if open_rx.recv().is_err() {
                return; // the gateway has gone
            }
            decoder.lock().unwrap_or_else(|e| e.into_inner()).reset();
        });
    }
    {
        let (zenoh, out, batch, decoder) =
            (zenoh.clone(), out.clone(), batch.clone(), decoder.clone());
        let every = if opts.reads {
            BATCH_EVERY_RECORDING
        } else {
            BATCH_EVERY
        };
        std::thread::spawn(move || loop {
            std::thread::sleep(every);
            send_batch(&zenoh, &batch, &decoder, &out);
        });
    }
    // Commands from the gateway until it closes stdin.
    for line in stdin.lines() {
        let Ok(line) = line else { break };
        let mut parts = line.splitn(3, ' ');
        match (parts.next(), parts.next(), parts.next()) {
            (Some("put"), Some(key), Some(hex)) => {
                if let Some(payload) = ifi_client::decode::hex_to_bytes(hex) {
                    zenoh.put(key, payload);
                }
            }
            (Some("open"), None, None) => {
                let _ = open_tx.send(());
            }
            _ => eprintln!("ifi-gateway-live: ignored command {:.40}", line),
        }
    }
    // The gateway is stopping: what was read since the last batch goes to its recording.
    send_batch(&zenoh, &batch, &decoder, &out);
    ExitCode::SUCCESS
}

/// The gateway's first line: its config file (or Zenoh's defaults), then each key it set.
fn read_config(line: &str) -> Result<zenoh::Config, String> {
    let v: Value = serde_json::from_str(line).map_err(|e| e.to_string())?;
    let mut config = match v.get("file") {
        Some(Value::String(path)) => {
            zenoh::Config::from_file(path).map_err(|e| format!("{path}: {e}"))?
        }
        Some(Value::Null) | None => zenoh::Config::default(),
        Some(_) => return Err("\"file\" must be a path or null".into()),
    };
    let set = match v.get("set") {
        Some(Value::Object(set)) => Some(set),
        None => None,
        Some(_) => return Err("\"set\" must be an object".into()),
    };
    for (key, value) in set.into_iter().flatten() {
        let Value::String(value) = value else {
            return Err(format!("{key}: the value must be JSON text"));
        };
        config
            .insert_json5(key, value)
            .map_err(|e| format!("{key}: {e}"))?;
    }
    Ok(config)
}

/// A transport or authentication the config uses that this build leaves out (TCP only by
/// default), where Zenoh itself would only say the protocol is not supported.
fn missing_feature(config: &zenoh::Config) -> Option<&'static str> {
    let endpoints = ["listen/endpoints", "connect/endpoints"]
        .map(|key| config.get_json(key).unwrap_or_default())
        .concat();
    if !cfg!(feature = "tls") && endpoints.contains("\"tls/") {
        return Some("TLS");
    }
    let usrpwd: Value = config
        .get_json("transport/auth/usrpwd")
        .ok()
        .and_then(|text| serde_json::from_str(&text).ok())
        .unwrap_or_default();
    let asks = usrpwd
        .as_object()
        .is_some_and(|fields| fields.values().any(|v| !v.is_null()));
    if !cfg!(feature = "usrpwd") && asks {
        return Some("user/password authentication");
    }
    None
}

/// The reads and events since the last batch, and the decoder's counters; sent when nothing
/// was read too, as it is the gateway's clock for health.
fn send_batch(
    zenoh: &Zenoh,
    batch: &Mutex<Batch>,
    decoder: &Mutex<StreamDecoder>,
    out: &Mutex<std::io::Stdout>,
) {
    let taken = std::mem::take(&mut *batch.lock().unwrap_or_else(|e| e.into_inner()));
    let d = decoder.lock().unwrap_or_else(|e| e.into_inner());
    let s = &d.stats;
    let stats = json!({
        "bytes_in": s.bytes_in, "bytes_discarded": s.bytes_discarded,
        "bytes_shared": s.bytes_shared,
        "packets": {"oi": s.oi, "legacy": s.legacy, "extended": s.extended,
                    "status": s.status, "undefined": s.undefined},
        "locks": s.locks, "resyncs": s.resyncs,
        "candidates_rejected": s.candidates_rejected, "team_changes": s.team_changes,
        "mode_changes": s.mode_changes, "phases_undecided": s.phases_undecided,
        "locked": d.locked(), "team": d.team(),
        "detected": d.detected().map(source_name),
        "phase_undecided": d.phase_undecided(),
        "next_seq": d.next_seq,
        "published": zenoh.published.load(Ordering::Relaxed),
    });
    drop(d);
    say(
        out,
        &json!({"read_bytes": taken.read_bytes, "reads": taken.reads,
                "events": taken.events, "stats": stats}),
    );
}

/// Read, decode and publish until a read fails, and say why; every read goes to the batch
/// for recording.
///
/// This runs as a task on Zenoh's TX runtime, the thread that writes to the links: a put
/// wakes the link's writer on this same thread, which runs once this task waits for the next
/// read. A packet then costs one wake-up and one socket write for its frame and raw packet
/// together, where a reader thread of its own woke Zenoh's writer for each put.
async fn read_device(
    opts: Arc<Options>,
    zenoh: Arc<Zenoh>,
    decoder: Arc<Mutex<StreamDecoder>>,
    batch: Arc<Mutex<Batch>>,
) -> String {
    use std::os::unix::fs::OpenOptionsExt;
    let port = match std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY)
        .open(&opts.device)
    {
        Ok(f) => f,
        Err(e) => return e.to_string(),
    };
    let mut vmin = Vmin::new(&port);
    // Readable only: a tty is always writable, and epoll watching that too woke this thread
    // for every byte in, whatever VMIN says.
    // SAFETY: the AsyncFd owns the file, so its descriptor stays open while registered.
    let port = match unsafe { AsyncFd::register_with_interest(port, Interest::READABLE) } {
        Ok(p) => p,
        Err(e) => return e.to_string(),
    };
    let mut buf = [0u8; 4096];
    loop {
        let mut ready = match port.readable().await {
            Ok(r) => r,
            Err(e) => return e.to_string(),
        };
        let n = match ready.try_io(|f| f.get_ref().read(&mut buf)) {
            Err(_would_block) => continue,
            Ok(Ok(0)) => return "device returned no data (disconnected?)".into(),
            Ok(Ok(n)) => n,
            Ok(Err(e)) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Ok(Err(e)) => return e.to_string(),
        };
        if n < buf.len() {
            // The read took all there was: wait for more without a read that says so.
            ready.clear_ready();
        }
        drop(ready);
        let t = now_ns();
        let (events, wanted) = {
            let mut d = decoder.lock().unwrap_or_else(|e| e.into_inner());
            (d.receive_data(&buf[..n], t), d.bytes_wanted())
        };
        let mut noted = Vec::new();
        for event in &events {
            match event {
                Event::Frame(frame) => {
                    let team = frame.team();
                    let kind = frame.kind().as_str();
                    zenoh.put(
                        &format!("{}/{team}/{kind}", opts.prefix),
                        frame.to_msgpack(),
                    );
                    put_raw(
                        &zenoh,
                        &opts.prefix,
                        RawPacket {
                            seq: frame.seq(),
                            rx_time_ns: frame.rx_time_ns(),
                            frame: kind.to_string(),
                            team,
                            raw: frame.raw().to_vec(),
                        },
                    );
                }
                Event::UndefinedFrame {
                    seq,
                    team,
                    raw,
                    rx_time_ns,
                } => put_raw(
                    &zenoh,
                    &opts.prefix,
                    RawPacket {
                        seq: *seq,
                        rx_time_ns: *rx_time_ns,
                        frame: "undefined".into(),
                        team: *team,
                        raw: raw.clone(),
                    },
                ),
                other => noted.extend(event_json(other)),
            }
        }
        vmin.set(wanted);
        let mut b = batch.lock().unwrap_or_else(|e| e.into_inner());
        b.read_bytes += n;
        if opts.reads {
            b.reads.push(json!([t, bytes_to_hex(&buf[..n])]));
        }
        b.events.extend(noted);
    }
}

/// A raw packet on its team's raw key, after its frame (when it had one).
fn put_raw(zenoh: &Zenoh, prefix: &str, raw: RawPacket) {
    let key = format!("{prefix}/{}/raw", raw.team);
    zenoh.put(&key, Message::Raw(raw).to_msgpack());
}

/// The tty's VMIN, from the decoder's `bytes_wanted` (VTIME 0): a packet that a USB adapter
/// hands over two bytes a millisecond wakes the reader once, at its last byte. A device
/// that refuses keeps waking for every byte.
struct Vmin {
    fd: std::os::fd::RawFd,
    now: Option<usize>,
    works: bool,
}

impl Vmin {
    fn new(port: &std::fs::File) -> Vmin {
        use std::os::fd::AsRawFd;
        Vmin {
            fd: port.as_raw_fd(),
            now: None,
            works: true,
        }
    }

    fn set(&mut self, count: usize) {
        let count = count.clamp(1, 255);
        if !self.works || self.now == Some(count) {
            return;
        }
        // SAFETY: a termios the kernel fills, for an fd this reader owns and keeps open.
        let ok = unsafe {
            let mut attr: libc::termios = std::mem::zeroed();
            libc::tcgetattr(self.fd, &mut attr) == 0 && {
                attr.c_cc[libc::VMIN] = count as libc::cc_t;
                attr.c_cc[libc::VTIME] = 0;
                libc::tcsetattr(self.fd, libc::TCSANOW, &attr) == 0
            }
        };
        self.works = ok;
        self.now = Some(count);
    }
}
