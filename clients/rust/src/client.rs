//! A Zenoh session to one or more gateways: typed subscriptions, queries of the latest values,
//! the last minutes a gateway kept (`history`), health and the team's map, and the list of
//! gateways alive.
//!
//! A subscription names the type it delivers: [`StatusFrame`] (or any other frame type),
//! [`Frame`] for every frame kind, [`RawPacket`] for the raw packets, or [`Message`] with a
//! [`Topic`] chosen at run time. With history (the default), the gateways' caches hand over
//! the latest message of every matching key the moment it joins, and gateways that start later
//! are found by themselves. Every payload is checked as if the network lied (see
//! [`crate::protocol::validate`]): one that is not what a gateway would have sent under its key
//! is counted in [`Subscription::errors`], never delivered. Messages are decoded on Zenoh's
//! thread and handed over through a bounded queue; a receiver that falls behind loses the
//! oldest (counted in [`Subscription::dropped`]) rather than slowing Zenoh down.
//!
//! ```no_run
//! # async fn run() -> Result<(), ifi_client::Error> {
//! use ifi_client::{Client, ClientOptions, StatusFrame};
//!
//! let client = Client::open(ClientOptions::client("tcp/127.0.0.1:7447")).await?;
//! let mut status = client.subscribe::<StatusFrame>().team(1234).await?;
//! while let Some(frame) = status.recv().await {
//!     println!("team {}: {:.2} V", frame.team, frame.main_battery_volts);
//! }
//! # Ok(()) }
//! ```
//!
//! A program without an async runtime opens with [`Client::open_blocking`], declares with
//! [`SubscriptionBuilder::wait`] and receives with [`Subscription::blocking_recv`].

use std::collections::{BTreeMap, VecDeque};
use std::fmt;
use std::future::{Future, IntoFuture};
use std::marker::PhantomData;
use std::path::PathBuf;
use std::pin::Pin as Pinned;
use std::str::FromStr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use tokio::sync::Notify;
use zenoh::sample::Sample;
use zenoh::Wait;
use zenoh_ext::{AdvancedSubscriberBuilderExt, HistoryConfig};

use crate::protocol::keys::{self, KeyError, ParsedKey};
use crate::protocol::layout::ParseNameError;
use crate::protocol::messages::{
    ExtendedFrame, Frame, FrameKind, Health, Kind, LegacyFrame, Message, OiFrame, RawPacket,
    StatusFrame,
};
use crate::protocol::names::TeamMap;

const QUEUE: usize = 1024;
const QUERY_TIMEOUT: Duration = Duration::from_secs(2);
/// A history query's replies: minutes of frames, one reply each.
const HISTORY_TIMEOUT: Duration = Duration::from_secs(10);
/// How long `open` waits to hear the gateway it is pinned to.
const PIN_WAIT: Duration = Duration::from_secs(2);

/// What failed in the client: the session, a Zenoh operation, or a key it was asked to build.
/// Faults in received payloads are not errors here: they are counted and skipped.
#[derive(Debug)]
#[non_exhaustive]
pub enum Error {
    /// Session options or a config file Zenoh refused.
    Config {
        /// What Zenoh said.
        source: zenoh::Error,
    },
    /// A Zenoh operation that failed.
    Zenoh {
        /// The operation: `open`, `subscribe`, `get`, ...
        op: &'static str,
        /// What Zenoh said.
        source: zenoh::Error,
    },
    /// A key that cannot be built (a team above 4095, a prefix with a wildcard).
    Key(KeyError),
    /// The gateway refused a history query with an error reply (its reply budget spent,
    /// say; see [`Client::history`] for whose refusal counts): its reason, at most 300
    /// characters, none a terminal would act on.
    Refused {
        /// The key asked for.
        key: String,
        /// What the gateway said.
        reason: String,
    },
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Config { source } => write!(f, "bad session options: {source}"),
            Error::Zenoh { op, source } => write!(f, "zenoh {op}: {source}"),
            Error::Key(e) => write!(f, "{e}"),
            Error::Refused { key, reason } => {
                write!(
                    f,
                    "the gateway refused the history query for {key}: {reason}"
                )
            }
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Config { source } | Error::Zenoh { source, .. } => Some(&**source),
            Error::Key(e) => Some(e),
            Error::Refused { .. } => None,
        }
    }
}

impl From<KeyError> for Error {
    fn from(e: KeyError) -> Error {
        Error::Key(e)
    }
}

fn zerr(op: &'static str) -> impl Fn(zenoh::Error) -> Error {
    move |source| Error::Zenoh { op, source }
}

/// A Zenoh session's role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum SessionMode {
    /// Talks to other peers directly (and through routers).
    Peer,
    /// Talks only through the one router it connects to: what a laptop behind a gateway uses.
    Client,
    /// Routes for others.
    Router,
}

impl SessionMode {
    /// The name Zenoh's config uses.
    pub fn as_str(self) -> &'static str {
        match self {
            SessionMode::Peer => "peer",
            SessionMode::Client => "client",
            SessionMode::Router => "router",
        }
    }
}

impl fmt::Display for SessionMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for SessionMode {
    type Err = ParseNameError;

    fn from_str(s: &str) -> Result<SessionMode, ParseNameError> {
        match s {
            "peer" => Ok(SessionMode::Peer),
            "client" => Ok(SessionMode::Client),
            "router" => Ok(SessionMode::Router),
            _ => Err(ParseNameError::new(
                "session mode",
                "peer, client or router",
                s,
            )),
        }
    }
}

/// The session options every ifi tool takes. Start from [`ClientOptions::client`],
/// [`ClientOptions::peer`] or `default()`, then set what you need.
#[derive(Debug, Clone, Default)]
#[non_exhaustive]
pub struct ClientOptions {
    /// The session's role; None: the config file's, else peer.
    pub mode: Option<SessionMode>,
    /// Endpoints to connect to (`tcp/HOST:7447`).
    pub connect: Vec<String>,
    /// Endpoints to listen on.
    pub listen: Vec<String>,
    /// Multicast scouting; None: the config file's, else Zenoh's default (on).
    pub multicast: Option<bool>,
    /// A Zenoh config file (JSON5/YAML) for TLS, user/password, access control.
    pub config_file: Option<PathBuf>,
    /// The gateways' `--prefix` (default "ifi").
    pub prefix: Option<String>,
    /// Pin to one gateway: accept only what that gateway's Zenoh session sends (see
    /// [`Client::rejected`]). Session ids are not signatures: this guards against mistakes
    /// and a second gateway, not an attacker.
    pub gateway: Option<String>,
}

impl ClientOptions {
    /// Client mode through one router or gateway endpoint, multicast scouting off.
    pub fn client(endpoint: &str) -> Self {
        ClientOptions::default()
            .mode(SessionMode::Client)
            .connect(endpoint)
            .multicast(false)
    }

    /// Peer mode, finding gateways by multicast scouting.
    pub fn peer() -> Self {
        ClientOptions::default().mode(SessionMode::Peer)
    }

    /// The session's role.
    pub fn mode(mut self, mode: SessionMode) -> Self {
        self.mode = Some(mode);
        self
    }

    /// Adds an endpoint to connect to.
    pub fn connect(mut self, endpoint: &str) -> Self {
        self.connect.push(endpoint.into());
        self
    }

    /// Adds an endpoint to listen on.
    pub fn listen(mut self, endpoint: &str) -> Self {
        self.listen.push(endpoint.into());
        self
    }

    /// Multicast scouting on or off.
    pub fn multicast(mut self, on: bool) -> Self {
        self.multicast = Some(on);
        self
    }

    /// A Zenoh config file; the options set here override it.
    pub fn config_file(mut self, path: impl Into<PathBuf>) -> Self {
        self.config_file = Some(path.into());
        self
    }

    /// The gateways' key prefix.
    pub fn prefix(mut self, prefix: &str) -> Self {
        self.prefix = Some(prefix.into());
        self
    }

    /// Pin to the gateway of this name (see [`ClientOptions::gateway`](Self#structfield.gateway)).
    pub fn gateway(mut self, name: &str) -> Self {
        self.gateway = Some(name.into());
        self
    }

    /// The Zenoh config these options make.
    pub fn to_config(&self) -> Result<zenoh::Config, Error> {
        let cfg_err = |source: zenoh::Error| Error::Config { source };
        let mut c = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path).map_err(cfg_err)?,
            None => zenoh::Config::default(),
        };
        if self.mode.is_some() || self.config_file.is_none() {
            let mode = self.mode.unwrap_or(SessionMode::Peer);
            c.insert_json5("mode", &json(mode.as_str()))
                .map_err(cfg_err)?;
        }
        if !self.connect.is_empty() {
            c.insert_json5("connect/endpoints", &json(&self.connect))
                .map_err(cfg_err)?;
        }
        if !self.listen.is_empty() {
            c.insert_json5("listen/endpoints", &json(&self.listen))
                .map_err(cfg_err)?;
        }
        if let Some(m) = self.multicast {
            c.insert_json5("scouting/multicast/enabled", &json(&m))
                .map_err(cfg_err)?;
        }
        Ok(c)
    }
}

/// JSON text of a value, for Zenoh's `insert_json5`.
fn json<T: serde::Serialize + ?Sized>(value: &T) -> String {
    serde_json::to_string(value).unwrap_or_default()
}

/// The keys a subscription covers, for a [`Message`] subscription chosen at run time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Topic {
    /// `<prefix>/<team>/oi`.
    Oi,
    /// `<prefix>/<team>/legacy`.
    Legacy,
    /// `<prefix>/<team>/extended`.
    Extended,
    /// `<prefix>/<team>/status`.
    Status,
    /// Every frame kind (not raw, not the team's map): `<prefix>/<team>/*`.
    AnyFrame,
    /// `<prefix>/<team>/raw`: every accepted packet.
    Raw,
}

impl Topic {
    /// The kind chunk of the key: a kind's name, or `*`.
    pub fn as_str(self) -> &'static str {
        match self {
            Topic::Oi => "oi",
            Topic::Legacy => "legacy",
            Topic::Extended => "extended",
            Topic::Status => "status",
            Topic::AnyFrame => keys::ANY,
            Topic::Raw => "raw",
        }
    }

    /// The topic of a kind chunk (`status`, `raw`, `*`, ...).
    pub fn parse(s: &str) -> Option<Topic> {
        s.parse().ok()
    }
}

impl fmt::Display for Topic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Topic {
    type Err = ParseNameError;

    fn from_str(s: &str) -> Result<Topic, ParseNameError> {
        Ok(match s {
            "oi" => Topic::Oi,
            "legacy" => Topic::Legacy,
            "extended" => Topic::Extended,
            "status" => Topic::Status,
            "*" => Topic::AnyFrame,
            "raw" => Topic::Raw,
            _ => {
                return Err(ParseNameError::new(
                    "topic",
                    "oi, legacy, extended, status, raw or *",
                    s,
                ))
            }
        })
    }
}

mod sealed {
    pub trait Sealed {}
}

/// What a subscription can deliver: one frame type, [`Frame`] (every frame kind),
/// [`RawPacket`], or [`Message`] (the [`Topic`] set on the builder, every frame kind unless
/// told otherwise). Implemented for those types only.
pub trait Telemetry: sealed::Sealed + TryFrom<Message> + Send + 'static {
    /// The topic a subscription of this type covers.
    const TOPIC: Topic;
}

macro_rules! telemetry {
    ($($ty:ty => $topic:ident),* $(,)?) => {$(
        impl sealed::Sealed for $ty {}
        impl Telemetry for $ty {
            const TOPIC: Topic = Topic::$topic;
        }
    )*};
}

telemetry!(
    OiFrame => Oi,
    LegacyFrame => Legacy,
    ExtendedFrame => Extended,
    StatusFrame => Status,
    Frame => AnyFrame,
    RawPacket => Raw,
    Message => AnyFrame,
);

/// Why [`Subscription::recv_timeout`] returned without a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum RecvTimeoutError {
    /// Nothing arrived in time; the subscription is still open.
    Timeout,
    /// The subscription ended (undeclared, or the session closed) and nothing is left.
    Closed,
}

impl fmt::Display for RecvTimeoutError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            RecvTimeoutError::Timeout => "no message within the timeout",
            RecvTimeoutError::Closed => "the subscription is closed",
        })
    }
}

impl std::error::Error for RecvTimeoutError {}

/// Why [`Subscription::try_recv`] returned without a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum TryRecvError {
    /// Nothing is waiting; the subscription is still open.
    Empty,
    /// The subscription ended and nothing is left.
    Closed,
}

impl fmt::Display for TryRecvError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            TryRecvError::Empty => "no message waiting",
            TryRecvError::Closed => "the subscription is closed",
        })
    }
}

impl std::error::Error for TryRecvError {}

#[derive(Default, Debug)]
struct SubStats {
    dropped: AtomicU64,
    errors: AtomicU64,
}

/// A subscription's counters, readable from anywhere while it runs (cheap to clone).
#[derive(Debug, Clone, Default)]
pub struct Counters(Arc<SubStats>);

impl Counters {
    /// Oldest messages dropped because the receiver fell more than 1024 behind.
    pub fn dropped(&self) -> u64 {
        self.0.dropped.load(Ordering::Relaxed)
    }

    /// Payloads that were not what a gateway would have sent under their key.
    pub fn errors(&self) -> u64 {
        self.0.errors.load(Ordering::Relaxed)
    }
}

struct QueueState<T> {
    items: VecDeque<T>,
    closed: bool,
}

/// The newest `QUEUE` messages; the oldest goes when a new one finds it full. Readable from
/// async code (`ready`) and from plain threads (`arrived`).
struct Queue<T> {
    state: Mutex<QueueState<T>>,
    ready: Notify,
    arrived: Condvar,
}

impl<T> Default for Queue<T> {
    fn default() -> Self {
        Queue {
            state: Mutex::new(QueueState {
                items: VecDeque::new(),
                closed: false,
            }),
            ready: Notify::new(),
            arrived: Condvar::new(),
        }
    }
}

impl<T> Queue<T> {
    fn lock(&self) -> std::sync::MutexGuard<'_, QueueState<T>> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Returns true when the oldest message had to go to make room.
    fn push(&self, msg: T) -> bool {
        let mut guard = self.lock();
        let full = guard.items.len() >= QUEUE;
        if full {
            guard.items.pop_front();
        }
        guard.items.push_back(msg);
        drop(guard);
        self.ready.notify_one();
        self.arrived.notify_one();
        full
    }

    fn close(&self) {
        self.lock().closed = true;
        self.ready.notify_one();
        self.arrived.notify_all();
    }

    fn try_pop(&self) -> Result<T, TryRecvError> {
        let mut guard = self.lock();
        match guard.items.pop_front() {
            Some(msg) => Ok(msg),
            None if guard.closed => Err(TryRecvError::Closed),
            None => Err(TryRecvError::Empty),
        }
    }

    async fn pop(&self) -> Option<T> {
        loop {
            let notified = self.ready.notified();
            match self.try_pop() {
                Ok(msg) => return Some(msg),
                Err(TryRecvError::Closed) => return None,
                Err(TryRecvError::Empty) => notified.await,
            }
        }
    }

    fn blocking_pop(&self, timeout: Option<Duration>) -> Result<T, RecvTimeoutError> {
        let deadline = timeout.map(|t| Instant::now() + t);
        let mut guard = self.lock();
        loop {
            if let Some(msg) = guard.items.pop_front() {
                return Ok(msg);
            }
            if guard.closed {
                return Err(RecvTimeoutError::Closed);
            }
            guard = match deadline {
                None => self.arrived.wait(guard).unwrap_or_else(|e| e.into_inner()),
                Some(d) => {
                    let left = d.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        return Err(RecvTimeoutError::Timeout);
                    }
                    self.arrived
                        .wait_timeout(guard, left)
                        .unwrap_or_else(|e| e.into_inner())
                        .0
                }
            };
        }
    }
}

/// Closes the queue when Zenoh drops the subscriber's callback (undeclared, or the session
/// closed), so a receiver learns it is closed instead of waiting for ever.
struct CloseOnDrop<T>(Arc<Queue<T>>);

impl<T> Drop for CloseOnDrop<T> {
    fn drop(&mut self) {
        self.0.close();
    }
}

/// Held only so that dropping it undeclares the subscriber.
#[allow(dead_code)]
enum Handle {
    Advanced(zenoh_ext::AdvancedSubscriber<()>),
    Plain(zenoh::pubsub::Subscriber<()>),
}

/// A live subscription delivering `T`s in arrival order; dropping it undeclares it.
pub struct Subscription<T> {
    queue: Arc<Queue<T>>,
    counters: Counters,
    _handle: Handle,
}

impl<T: Send + 'static> Subscription<T> {
    /// The next message; None once the subscription is closed and drained.
    pub async fn recv(&mut self) -> Option<T> {
        self.queue.pop().await
    }

    /// The next message within `timeout`. Needs a tokio runtime with its timer.
    pub async fn recv_timeout(&mut self, timeout: Duration) -> Result<T, RecvTimeoutError> {
        match tokio::time::timeout(timeout, self.queue.pop()).await {
            Ok(Some(msg)) => Ok(msg),
            Ok(None) => Err(RecvTimeoutError::Closed),
            Err(_) => Err(RecvTimeoutError::Timeout),
        }
    }

    /// A message already waiting, without waiting for one.
    pub fn try_recv(&mut self) -> Result<T, TryRecvError> {
        self.queue.try_pop()
    }

    /// The next message, blocking this thread: for programs without an async runtime (never
    /// call it from async code). None once the subscription is closed and drained.
    pub fn blocking_recv(&mut self) -> Option<T> {
        self.queue.blocking_pop(None).ok()
    }

    /// The next message within `timeout`, blocking this thread.
    pub fn blocking_recv_timeout(&mut self, timeout: Duration) -> Result<T, RecvTimeoutError> {
        self.queue.blocking_pop(Some(timeout))
    }

    /// Oldest messages dropped because the receiver fell more than 1024 behind.
    pub fn dropped(&self) -> u64 {
        self.counters.dropped()
    }

    /// Payloads that were not what a gateway would have sent under their key.
    pub fn errors(&self) -> u64 {
        self.counters.errors()
    }

    /// The counters, to read them from elsewhere while the subscription runs.
    pub fn counters(&self) -> Counters {
        self.counters.clone()
    }

    /// The subscription as an async stream; its counters stay readable on the stream.
    pub fn into_stream(self) -> SubscriptionStream<T> {
        let counters = self.counters.clone();
        let inner = futures::stream::unfold(self, |mut sub| async move {
            let msg = sub.recv().await?;
            Some((msg, sub))
        });
        SubscriptionStream {
            counters,
            inner: Box::pin(inner),
        }
    }
}

/// A [`Subscription`] as a [`futures::Stream`], with its counters.
pub struct SubscriptionStream<T> {
    counters: Counters,
    inner: Pinned<Box<dyn futures::Stream<Item = T> + Send>>,
}

impl<T> SubscriptionStream<T> {
    /// Oldest messages dropped because the receiver fell more than 1024 behind.
    pub fn dropped(&self) -> u64 {
        self.counters.dropped()
    }

    /// Payloads that were not what a gateway would have sent under their key.
    pub fn errors(&self) -> u64 {
        self.counters.errors()
    }

    /// The counters, to read them from elsewhere.
    pub fn counters(&self) -> Counters {
        self.counters.clone()
    }
}

impl<T> futures::Stream for SubscriptionStream<T> {
    type Item = T;

    fn poll_next(mut self: Pinned<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<T>> {
        self.inner.as_mut().poll_next(cx)
    }
}

/// A subscription delivering through a callback; dropping it undeclares it.
pub struct CallbackSubscription {
    counters: Counters,
    _handle: Handle,
}

impl CallbackSubscription {
    /// Payloads that were not what a gateway would have sent under their key.
    pub fn errors(&self) -> u64 {
        self.counters.errors()
    }

    /// The counters, to read them from elsewhere.
    pub fn counters(&self) -> Counters {
        self.counters.clone()
    }
}

/// A subscription being set up: choose the team and history, then `.await` it (or
/// [`wait`](Self::wait) for it outside async code). Made by [`Client::subscribe`].
#[must_use = "a subscription is declared only when the builder is awaited"]
pub struct SubscriptionBuilder<'a, T> {
    client: &'a Client,
    topic: Topic,
    team: Option<u16>,
    history: bool,
    _delivers: PhantomData<fn() -> T>,
}

impl<'a, T: Telemetry> SubscriptionBuilder<'a, T> {
    /// One team's messages (`Some(team)` or a number), or every team's (`None`, the default).
    /// A team above 4095 fails when the subscription is declared.
    pub fn team(mut self, team: impl Into<Option<u16>>) -> Self {
        self.team = team.into();
        self
    }

    /// Whether to receive the latest message of every matching key on joining (default on).
    pub fn history(mut self, history: bool) -> Self {
        self.history = history;
        self
    }

    /// Deliver through `callback`, called on a Zenoh thread: keep it short and never block
    /// in it.
    pub fn callback<F>(self, callback: F) -> CallbackSubscriptionBuilder<'a, T, F>
    where
        F: Fn(T) + Send + Sync + 'static,
    {
        CallbackSubscriptionBuilder {
            inner: self,
            callback,
        }
    }

    /// Declare the subscription, blocking this thread: for programs without an async
    /// runtime.
    pub fn wait(self) -> Result<Subscription<T>, Error> {
        let (queue, counters, deliver) = self.queue();
        let handle = self
            .client
            .declare_blocking::<T, _>(self.spec(), deliver, &counters)?;
        Ok(Subscription {
            queue,
            counters,
            _handle: handle,
        })
    }

    fn spec(&self) -> Spec {
        Spec {
            topic: self.topic,
            team: self.team,
            history: self.history,
        }
    }

    #[allow(clippy::type_complexity)]
    fn queue(&self) -> (Arc<Queue<T>>, Counters, impl Fn(T) + Send + Sync + 'static) {
        let queue = Arc::new(Queue::default());
        let counters = Counters::default();
        let stats = counters.0.clone();
        let closer = CloseOnDrop(queue.clone());
        let deliver = move |msg| {
            if closer.0.push(msg) {
                stats.dropped.fetch_add(1, Ordering::Relaxed);
            }
        };
        (queue, counters, deliver)
    }
}

impl<T> SubscriptionBuilder<'_, T> {
    /// For a [`Message`] subscription: which keys it covers (every frame kind by default).
    pub fn topic(mut self, topic: Topic) -> Self
    where
        T: IsMessage,
    {
        self.topic = topic;
        self
    }
}

/// Only [`Message`] subscriptions choose their topic at run time.
pub trait IsMessage: sealed::Sealed {}
impl IsMessage for Message {}

impl<'a, T: Telemetry> IntoFuture for SubscriptionBuilder<'a, T> {
    type Output = Result<Subscription<T>, Error>;
    type IntoFuture = Pinned<Box<dyn Future<Output = Self::Output> + Send + 'a>>;

    fn into_future(self) -> Self::IntoFuture {
        Box::pin(async move {
            let (queue, counters, deliver) = self.queue();
            let handle = self
                .client
                .declare::<T, _>(self.spec(), deliver, &counters)
                .await?;
            Ok(Subscription {
                queue,
                counters,
                _handle: handle,
            })
        })
    }
}

/// A callback subscription being set up: `.await` it, or [`wait`](Self::wait) for it.
#[must_use = "a subscription is declared only when the builder is awaited"]
pub struct CallbackSubscriptionBuilder<'a, T, F> {
    inner: SubscriptionBuilder<'a, T>,
    callback: F,
}

impl<T: Telemetry, F: Fn(T) + Send + Sync + 'static> CallbackSubscriptionBuilder<'_, T, F> {
    /// Declare the subscription, blocking this thread.
    pub fn wait(self) -> Result<CallbackSubscription, Error> {
        let counters = Counters::default();
        let spec = self.inner.spec();
        let handle = self
            .inner
            .client
            .declare_blocking::<T, _>(spec, self.callback, &counters)?;
        Ok(CallbackSubscription {
            counters,
            _handle: handle,
        })
    }
}

impl<'a, T: Telemetry, F: Fn(T) + Send + Sync + 'static> IntoFuture
    for CallbackSubscriptionBuilder<'a, T, F>
{
    type Output = Result<CallbackSubscription, Error>;
    type IntoFuture = Pinned<Box<dyn Future<Output = Self::Output> + Send + 'a>>;

    fn into_future(self) -> Self::IntoFuture {
        Box::pin(async move {
            let counters = Counters::default();
            let spec = self.inner.spec();
            let handle = self
                .inner
                .client
                .declare::<T, _>(spec, self.callback, &counters)
                .await?;
            Ok(CallbackSubscription {
                counters,
                _handle: handle,
            })
        })
    }
}

/// What to declare.
#[derive(Clone, Copy)]
struct Spec {
    topic: Topic,
    team: Option<u16>,
    history: bool,
}

/// Set once the pinned gateway is first heard; waited on by async and blocking opens alike.
#[derive(Default)]
struct Heard {
    yes: Mutex<bool>,
    cv: Condvar,
    notify: Notify,
}

impl Heard {
    fn set(&self) {
        *self.yes.lock().unwrap_or_else(|e| e.into_inner()) = true;
        self.cv.notify_all();
        self.notify.notify_one();
    }

    fn blocking_wait(&self, timeout: Duration) {
        let guard = self.yes.lock().unwrap_or_else(|e| e.into_inner());
        let _ = self.cv.wait_timeout_while(guard, timeout, |yes| !*yes);
    }
}

/// A pinned gateway's session that sent no health this long may be replaced (a restart).
const PIN_SILENT: Duration = Duration::from_secs(3);

/// The pin to one gateway: its session id, learned from the first valid health heard under
/// its name (the id in the sample's timestamp; the gateway stamps its own samples), replaced
/// only once its liveliness token is gone or it has been silent `PIN_SILENT`.
struct Pin {
    name: String,
    session: Mutex<Option<(String, Instant)>>,
    rejected: AtomicU64,
}

impl Pin {
    fn learn(&self, id: Option<String>) -> bool {
        let Some(id) = id else { return false };
        let mut s = self.session.lock().unwrap_or_else(|e| e.into_inner());
        let take = match &*s {
            None => true,
            Some((known, heard)) => *known == id || heard.elapsed() > PIN_SILENT,
        };
        if take {
            *s = Some((id, Instant::now()));
        } else {
            self.rejected.fetch_add(1, Ordering::Relaxed);
        }
        take
    }

    fn forget(&self) {
        *self.session.lock().unwrap_or_else(|e| e.into_inner()) = None;
    }

    fn accept(&self, id: Option<String>) -> bool {
        let s = self.session.lock().unwrap_or_else(|e| e.into_inner());
        let ok = matches!((&*s, id), (Some((known, _)), Some(id)) if *known == id);
        if !ok {
            self.rejected.fetch_add(1, Ordering::Relaxed);
        }
        ok
    }
}

fn sample_session(sample: &Sample) -> Option<String> {
    sample.timestamp().map(|t| t.get_id().to_string())
}

/// The most of an error reply's text kept for a user.
const MAX_REFUSAL_TEXT: usize = 300;

/// An error reply's text from the network: at most [`MAX_REFUSAL_TEXT`] characters, control
/// and format characters (which a terminal or a page would act on) replaced by `?`.
fn refusal_text(payload: &[u8]) -> String {
    let head = &payload[..payload.len().min(4 * MAX_REFUSAL_TEXT)];
    String::from_utf8_lossy(head)
        .chars()
        .take(MAX_REFUSAL_TEXT)
        .map(|c| {
            if c.is_control() || is_format(c) {
                '?'
            } else {
                c
            }
        })
        .collect()
}

/// Unicode's format characters that reorder or hide text (bidi controls, zero-width ones),
/// and the line and paragraph separators.
fn is_format(c: char) -> bool {
    matches!(c, '\u{00AD}' | '\u{061C}' | '\u{180E}' | '\u{200B}'..='\u{200F}'
        | '\u{2028}'..='\u{202E}' | '\u{2060}'..='\u{206F}' | '\u{FEFF}' | '\u{FFF9}'..='\u{FFFB}')
}

/// Whether a sample or reply from session `id` gets through the pin (always, unpinned).
fn pinned_accept(pin: &Option<Arc<Pin>>, id: Option<String>) -> bool {
    pin.as_ref().is_none_or(|p| p.accept(id))
}

/// A Zenoh session to ifi-gateways.
pub struct Client {
    session: zenoh::Session,
    prefix: String,
    pin: Option<Arc<Pin>>,
    _pin_handles: Vec<Handle>,
    conflicts: AtomicU64,
}

impl Client {
    /// Open a session. A client whose router is down fails at once; retry if you need to.
    /// With [`ClientOptions::gateway`](ClientOptions#structfield.gateway), waits up to 2 s to
    /// hear that gateway (nothing is delivered before it is heard).
    pub async fn open(opts: ClientOptions) -> Result<Client, Error> {
        let (mut client, gateway) = Client::new(&opts, zenoh::open(opts.to_config()?).await)?;
        if let Some(name) = gateway {
            let (pin, heard) = client.pin(name);
            let health = client
                .session
                .declare_subscriber(keys::health_key(&client.prefix, &pin.name))
                .history(HistoryConfig::default().detect_late_publishers())
                .callback(on_pinned_health(&pin, &heard))
                .await
                .map_err(zerr("subscribe"))?;
            let token = client
                .session
                .liveliness()
                .declare_subscriber(keys::token_key(&client.prefix, &pin.name))
                .callback(on_pinned_token(&pin))
                .await
                .map_err(zerr("liveliness subscribe"))?;
            client._pin_handles = vec![Handle::Advanced(health), Handle::Plain(token)];
            let _ = tokio::time::timeout(PIN_WAIT, heard.notify.notified()).await;
        }
        Ok(client)
    }

    /// [`Client::open`], blocking this thread: for programs without an async runtime.
    pub fn open_blocking(opts: ClientOptions) -> Result<Client, Error> {
        let (mut client, gateway) = Client::new(&opts, zenoh::open(opts.to_config()?).wait())?;
        if let Some(name) = gateway {
            let (pin, heard) = client.pin(name);
            let health = client
                .session
                .declare_subscriber(keys::health_key(&client.prefix, &pin.name))
                .history(HistoryConfig::default().detect_late_publishers())
                .callback(on_pinned_health(&pin, &heard))
                .wait()
                .map_err(zerr("subscribe"))?;
            let token = client
                .session
                .liveliness()
                .declare_subscriber(keys::token_key(&client.prefix, &pin.name))
                .callback(on_pinned_token(&pin))
                .wait()
                .map_err(zerr("liveliness subscribe"))?;
            client._pin_handles = vec![Handle::Advanced(health), Handle::Plain(token)];
            heard.blocking_wait(PIN_WAIT);
        }
        Ok(client)
    }

    fn new(
        opts: &ClientOptions,
        session: Result<zenoh::Session, zenoh::Error>,
    ) -> Result<(Client, Option<String>), Error> {
        let prefix = keys::check_prefix(opts.prefix.as_deref().unwrap_or(keys::DEFAULT_PREFIX))?;
        let client = Client {
            session: session.map_err(zerr("open"))?,
            prefix,
            pin: None,
            _pin_handles: Vec::new(),
            conflicts: AtomicU64::new(0),
        };
        Ok((client, opts.gateway.clone()))
    }

    fn pin(&mut self, name: String) -> (Arc<Pin>, Arc<Heard>) {
        let pin = Arc::new(Pin {
            name,
            session: Mutex::new(None),
            rejected: AtomicU64::new(0),
        });
        self.pin = Some(pin.clone());
        (pin, Arc::default())
    }

    /// Samples and replies refused because they did not come from the pinned gateway's
    /// session (0 unpinned).
    pub fn rejected(&self) -> u64 {
        self.pin
            .as_ref()
            .map_or(0, |p| p.rejected.load(Ordering::Relaxed))
    }

    /// The Zenoh session, for what this client does not wrap.
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// The key expression of a topic for one team or all.
    pub fn key(&self, topic: Topic, team: Option<u16>) -> Result<String, Error> {
        Ok(keys::frame_key(&self.prefix, topic.as_str(), team)?)
    }

    /// A subscription delivering `T`: a frame type, [`Frame`], [`RawPacket`], or [`Message`].
    /// Every team's and with history unless the builder says otherwise; `.await` it.
    pub fn subscribe<T: Telemetry>(&self) -> SubscriptionBuilder<'_, T> {
        SubscriptionBuilder {
            client: self,
            topic: T::TOPIC,
            team: None,
            history: true,
            _delivers: PhantomData,
        }
    }

    /// The sample callback: checked as if the network lied, then delivered as a `T`.
    fn on_sample<T: Telemetry, F: Fn(T) + Send + Sync + 'static>(
        &self,
        topic: Topic,
        deliver: F,
        counters: &Counters,
    ) -> impl Fn(Sample) + Send + Sync + 'static {
        let prefix = self.prefix.clone();
        let pin = self.pin.clone();
        let stats = counters.0.clone();
        move |sample: Sample| {
            let error = || stats.errors.fetch_add(1, Ordering::Relaxed);
            let (team, kind) = match keys::parse_key(&prefix, sample.key_expr().as_str()) {
                Some(ParsedKey::Frame { team, kind }) => (team, kind),
                // The team's map shares the wildcard of every kind: it is not telemetry.
                Some(ParsedKey::Map { .. }) if topic == Topic::AnyFrame => return,
                _ => {
                    error();
                    return;
                }
            };
            if topic == Topic::AnyFrame && !matches!(kind, Kind::Frame(_)) {
                return;
            }
            if !pinned_accept(&pin, sample_session(&sample)) {
                return;
            }
            let payload = sample.payload().to_bytes();
            match Message::from_msgpack_for_key(&payload, kind, Some(team), None).map(T::try_from) {
                Ok(Ok(msg)) => deliver(msg),
                _ => {
                    error();
                }
            }
        }
    }

    async fn declare<T: Telemetry, F: Fn(T) + Send + Sync + 'static>(
        &self,
        spec: Spec,
        deliver: F,
        counters: &Counters,
    ) -> Result<Handle, Error> {
        let key = self.key(spec.topic, spec.team)?;
        let on_sample = self.on_sample(spec.topic, deliver, counters);
        let builder = self.session.declare_subscriber(key);
        Ok(if spec.history {
            // No max_samples: it caps a wildcard's whole reply and loses keys.
            let history = HistoryConfig::default().detect_late_publishers();
            let sub = builder.history(history).callback(on_sample).await;
            Handle::Advanced(sub.map_err(zerr("subscribe"))?)
        } else {
            let sub = builder.callback(on_sample).await;
            Handle::Plain(sub.map_err(zerr("subscribe"))?)
        })
    }

    fn declare_blocking<T: Telemetry, F: Fn(T) + Send + Sync + 'static>(
        &self,
        spec: Spec,
        deliver: F,
        counters: &Counters,
    ) -> Result<Handle, Error> {
        let key = self.key(spec.topic, spec.team)?;
        let on_sample = self.on_sample(spec.topic, deliver, counters);
        let builder = self.session.declare_subscriber(key);
        Ok(if spec.history {
            let history = HistoryConfig::default().detect_late_publishers();
            let sub = builder.history(history).callback(on_sample).wait();
            Handle::Advanced(sub.map_err(zerr("subscribe"))?)
        } else {
            let sub = builder.callback(on_sample).wait();
            Handle::Plain(sub.map_err(zerr("subscribe"))?)
        })
    }

    /// The current value of a frame kind for a team, by query. Replies that are not what
    /// the gateway would have sent under that key are skipped: the first valid one wins.
    pub async fn latest(&self, kind: FrameKind, team: u16) -> Result<Option<Frame>, Error> {
        let key = keys::frame_key(&self.prefix, kind.as_str(), Some(team))?;
        let replies = self.query(&key, Kind::Frame(kind)).await?;
        Ok(replies.into_iter().find_map(|m| Frame::try_from(m).ok()))
    }

    /// What the gateway kept of a frame kind for a team over the last `since` (its
    /// `serve --history-seconds`, 5 minutes by default), oldest first: every stored frame, by
    /// a query with Zenoh's time range (`<key>?_time=[now(-since)..]`). Each reply is checked
    /// as [`latest`](Self::latest) checks its own (the key, every rule, the pin); the frames are
    /// sorted by `(rx_time_ns, seq)`. Empty if no gateway answered or none keeps history.
    ///
    /// One gateway's frames, as Python's `history`: pinned, the pinned gateway's; unpinned,
    /// the session the team's newest frame comes from, or else the one that answered most
    /// (more than one session answering is counted in [`conflicts`](Self::conflicts)).
    /// [`Error::Refused`] when that session answered with an error reply (a gateway whose
    /// reply budget is spent says why), or when no session answered but one refused.
    pub async fn history(
        &self,
        kind: FrameKind,
        team: u16,
        since: Duration,
    ) -> Result<Vec<Frame>, Error> {
        let key = keys::frame_key(&self.prefix, kind.as_str(), Some(team))?;
        let selector = time_selector(&key, since);
        let (replies, refusals) = self
            .replies_and_refusals(&selector, HISTORY_TIMEOUT)
            .await?;
        let mut by_session: BTreeMap<Option<String>, Vec<Frame>> = BTreeMap::new();
        for (session, key, payload) in replies {
            let msg = self.checked(&key, &payload, Kind::Frame(kind));
            if let Some(frame) = msg.and_then(|m| Frame::try_from(m).ok()) {
                by_session.entry(session).or_default().push(frame);
            }
        }
        // Whose history it is matters only when more than one session answered or refused.
        let others = refusals
            .iter()
            .filter(|(s, _)| !by_session.contains_key(&Some(s.clone())))
            .count();
        let speaker = if self.pin.is_none() && by_session.len() + others > 1 {
            self.speaker(team).await?
        } else {
            None
        };
        // The speaker's refusal stands whatever others answered; another's only when no
        // session answered at all (as Python's standing_refusal).
        let refused = refusals
            .iter()
            .find(|(s, _)| speaker.as_ref() == Some(s))
            .or_else(|| refusals.first().filter(|_| by_session.is_empty()));
        if let Some((_, reason)) = refused {
            return Err(Error::Refused {
                key,
                reason: reason.clone(),
            });
        }
        if self.pin.is_none() && by_session.len() > 1 {
            self.conflicts.fetch_add(1, Ordering::Relaxed);
        }
        let chosen = match speaker.map(Some) {
            Some(s) if by_session.contains_key(&s) => Some(s),
            _ => by_session
                .iter()
                .max_by_key(|(_, frames)| frames.len())
                .map(|(s, _)| s.clone()),
        };
        let mut frames = chosen
            .and_then(|s| by_session.remove(&s))
            .unwrap_or_default();
        frames.sort_by_key(|f| (f.rx_time_ns(), f.seq()));
        Ok(frames)
    }

    /// The team's map, as its gateway publishes it on `<prefix>/<team>/map` (`serve --map`),
    /// checked as hostile input (size, msgpack, every rule); None if no gateway answered.
    ///
    /// Any session may answer a query with a valid map, so a map counts only from the gateway
    /// that publishes the team's frames, as Python's `Maps` rules: pinned, the pinned
    /// gateway's session; unpinned, the session whose valid frame of the team is the newest
    /// (before any frame is heard, the map of the only session that offers one). A map from
    /// another session is refused and counted in [`conflicts`](Self::conflicts).
    pub async fn map(&self, team: u16) -> Result<Option<TeamMap>, Error> {
        let key = keys::map_key(&self.prefix, Some(team))?;
        let mut offered: Vec<(String, TeamMap)> = Vec::new();
        for (session, key, payload) in self.replies(&key, QUERY_TIMEOUT).await? {
            let Some(session) = session else { continue };
            if keys::parse_key(&self.prefix, &key) != Some(ParsedKey::Map { team }) {
                continue;
            }
            if let Ok(map) = TeamMap::from_msgpack(&payload) {
                offered.push((session, map));
            }
        }
        if self.pin.is_some() {
            // Every reply left came from the pinned gateway's session.
            return Ok(offered.into_iter().next().map(|(_, map)| map));
        }
        let speaker = self.speaker(team).await?;
        let mut sessions: Vec<&str> = offered.iter().map(|(s, _)| s.as_str()).collect();
        sessions.sort_unstable();
        sessions.dedup();
        let chosen = match &speaker {
            Some(speaker) => sessions.iter().position(|s| s == speaker),
            None if sessions.len() == 1 => Some(0),
            None => None,
        };
        if sessions.len() > usize::from(chosen.is_some()) {
            self.conflicts.fetch_add(1, Ordering::Relaxed);
        }
        let Some(chosen) = chosen.map(|i| sessions[i].to_string()) else {
            return Ok(None);
        };
        Ok(offered
            .into_iter()
            .find(|(s, _)| *s == chosen)
            .map(|(_, map)| map))
    }

    /// The session that speaks for `team` unpinned: the one whose valid frame or raw packet
    /// of the team is the newest, or None if none answered.
    async fn speaker(&self, team: u16) -> Result<Option<String>, Error> {
        let key = keys::frame_key(&self.prefix, keys::ANY, Some(team))?;
        let mut newest: Option<(u64, String)> = None;
        for (session, key, payload) in self.replies(&key, QUERY_TIMEOUT).await? {
            let Some(session) = session else { continue };
            let Some(ParsedKey::Frame { team: t, kind }) = keys::parse_key(&self.prefix, &key)
            else {
                continue;
            };
            let Ok(msg) = Message::from_msgpack_for_key(&payload, kind, Some(t), None) else {
                continue;
            };
            let at = match &msg {
                Message::Frame(f) => f.rx_time_ns(),
                Message::Raw(r) => r.rx_time_ns,
                _ => continue,
            };
            if newest.as_ref().is_none_or(|(t, _)| at > *t) {
                newest = Some((at, session));
            }
        }
        Ok(newest.map(|(_, s)| s))
    }

    /// Maps refused by [`map`](Self::map) unpinned because another session than the one that
    /// publishes the team's frames offered them (a forged map, or two gateways for one team).
    pub fn conflicts(&self) -> u64 {
        self.conflicts.load(Ordering::Relaxed)
    }

    /// The latest health message of a gateway (`"*"` for any); invalid replies are skipped.
    pub async fn health(&self, name: &str) -> Result<Option<Health>, Error> {
        let key = keys::health_key(&self.prefix, name);
        Ok(self.healths(&key).await?.into_iter().next())
    }

    async fn healths(&self, key: &str) -> Result<Vec<Health>, Error> {
        let replies = self.query(key, Kind::Health).await?;
        Ok(replies
            .into_iter()
            .filter_map(|m| Health::try_from(m).ok())
            .collect())
    }

    /// Every valid reply, each checked against the key it came under.
    async fn query(&self, key: &str, kind: Kind) -> Result<Vec<Message>, Error> {
        self.query_for(key, kind, QUERY_TIMEOUT).await
    }

    async fn query_for(
        &self,
        selector: &str,
        kind: Kind,
        timeout: Duration,
    ) -> Result<Vec<Message>, Error> {
        let replies = self.replies(selector, timeout).await?;
        Ok(replies
            .into_iter()
            .filter_map(|(_, key, payload)| self.checked(&key, &payload, kind))
            .collect())
    }

    /// A reply's payload if it is a valid message of `kind` under the key it came under.
    fn checked(&self, key: &str, payload: &[u8], kind: Kind) -> Option<Message> {
        match keys::parse_key(&self.prefix, key) {
            Some(ParsedKey::Gateway { name, health: true }) if kind == Kind::Health => {
                Message::from_msgpack_for_key(payload, kind, None, Some(&name)).ok()
            }
            Some(ParsedKey::Frame { team, kind: k }) if k == kind => {
                Message::from_msgpack_for_key(payload, kind, Some(team), None).ok()
            }
            _ => None,
        }
    }

    /// Every reply that got through the pin: the replier's session, the key and the payload.
    /// Zenoh's default consolidation keeps one reply per key, so any session's answer could
    /// hide the gateway's: take them all.
    async fn replies(
        &self,
        selector: &str,
        timeout: Duration,
    ) -> Result<Vec<(Option<String>, String, Vec<u8>)>, Error> {
        Ok(self.replies_and_refusals(selector, timeout).await?.0)
    }

    /// [`replies`](Self::replies), and each error reply from another session that got
    /// through the pin, with its session (Zenoh's own time-out answer is this session's).
    #[allow(clippy::type_complexity)]
    async fn replies_and_refusals(
        &self,
        selector: &str,
        timeout: Duration,
    ) -> Result<
        (
            Vec<(Option<String>, String, Vec<u8>)>,
            Vec<(String, String)>,
        ),
        Error,
    > {
        let replies = self
            .session
            .get(selector)
            .consolidation(zenoh::query::ConsolidationMode::None)
            .timeout(timeout)
            .await
            .map_err(zerr("get"))?;
        let own = self.session.zid().to_string();
        let (mut out, mut refusals) = (Vec::new(), Vec::new());
        while let Ok(reply) = replies.recv_async().await {
            let replier = reply.replier_id().map(|id| id.zid().to_string());
            if !pinned_accept(&self.pin, replier.clone()) {
                continue;
            }
            match reply.result() {
                Ok(sample) => {
                    let key = sample.key_expr().as_str().to_string();
                    out.push((replier, key, sample.payload().to_bytes().into_owned()));
                }
                Err(err) => match replier {
                    Some(r) if r != own => {
                        refusals.push((r, refusal_text(&err.payload().to_bytes())));
                    }
                    _ => {}
                },
            }
        }
        Ok((out, refusals))
    }

    /// Names of the gateways alive now: a liveliness token and a valid health answer under
    /// the same name (a token alone is anyone's to declare).
    pub async fn gateways(&self) -> Result<Vec<String>, Error> {
        let name = self.pin.as_ref().map_or(keys::ANY, |p| p.name.as_str());
        let answered: Vec<String> = self
            .healths(&keys::health_key(&self.prefix, name))
            .await?
            .into_iter()
            .map(|h| h.name)
            .collect();
        let replies = self
            .session
            .liveliness()
            .get(keys::token_key(&self.prefix, name))
            .timeout(QUERY_TIMEOUT)
            .await
            .map_err(zerr("liveliness get"))?;
        let mut names = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                if let Some(ParsedKey::Gateway {
                    name,
                    health: false,
                }) = keys::parse_key(&self.prefix, sample.key_expr().as_str())
                {
                    names.push(name);
                }
            }
        }
        names.retain(|n| answered.contains(n));
        names.sort();
        names.dedup();
        Ok(names)
    }

    /// Close the session; every subscription of it closes too.
    pub async fn close(self) -> Result<(), Error> {
        self.session.close().await.map_err(zerr("close"))
    }
}

/// `key` with Zenoh's time range parameter for the last `since`, in whole milliseconds (at
/// least one, so a zero `since` still names a range): `<key>?_time=[now(-120000ms)..]`.
fn time_selector(key: &str, since: Duration) -> String {
    let ms = since.as_millis().max(1);
    format!("{key}?_time=[now(-{ms}ms)..]")
}

fn on_pinned_health(pin: &Arc<Pin>, heard: &Arc<Heard>) -> impl Fn(Sample) + Send + Sync {
    let (p, h) = (pin.clone(), heard.clone());
    move |sample: Sample| {
        let payload = sample.payload().to_bytes();
        let ok = Message::from_msgpack_for_key(&payload, Kind::Health, None, Some(&p.name)).is_ok();
        if ok && p.learn(sample_session(&sample)) {
            h.set();
        }
    }
}

fn on_pinned_token(pin: &Arc<Pin>) -> impl Fn(Sample) + Send + Sync {
    let p = pin.clone();
    move |sample: Sample| {
        if sample.kind() == zenoh::sample::SampleKind::Delete {
            p.forget();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_full_queue_drops_the_oldest_and_closing_ends_it() {
        let q = Queue::default();
        let mut dropped = 0;
        for seq in 0..(QUEUE as u64 + 5) {
            dropped += u64::from(q.push(seq));
        }
        assert_eq!(dropped, 5);
        assert_eq!(q.pop().await, Some(5), "the five oldest went");
        assert_eq!(q.try_pop(), Ok(6));
        assert_eq!(q.blocking_pop(Some(Duration::ZERO)), Ok(7));
        q.close();
        let mut left = 0;
        while q.pop().await.is_some() {
            left += 1;
        }
        assert_eq!(
            left,
            QUEUE - 3,
            "what was queued is still delivered after close"
        );
        assert_eq!(q.try_pop(), Err(TryRecvError::Closed));
        assert_eq!(q.blocking_pop(None), Err(RecvTimeoutError::Closed));
    }

    #[test]
    fn a_client_error_names_its_source() {
        use std::error::Error as _;
        let e = Error::from(KeyError::Team { team: 5000 });
        let source = e.source().expect("a source");
        assert_eq!(source.to_string(), "team must be 0-4095 or *, not 5000");
        assert!(source.downcast_ref::<KeyError>().is_some());
        let bad = ClientOptions::default().config_file("/no/such/config.json5");
        let e = bad.to_config().expect_err("no such file");
        assert!(
            matches!(e, Error::Config { .. }) && e.source().is_some(),
            "{e}"
        );
        assert_eq!("router".parse::<SessionMode>(), Ok(SessionMode::Router));
        assert_eq!("*".parse::<Topic>(), Ok(Topic::AnyFrame));
        assert_eq!(Topic::Raw.to_string(), "raw");
    }

    #[test]
    fn a_history_query_names_the_range_in_milliseconds() {
        let key = "ifi/1234/status";
        assert_eq!(
            time_selector(key, Duration::from_secs(120)),
            "ifi/1234/status?_time=[now(-120000ms)..]"
        );
        assert_eq!(
            time_selector(key, Duration::from_micros(2500)),
            "ifi/1234/status?_time=[now(-2ms)..]"
        );
        assert_eq!(
            time_selector(key, Duration::ZERO),
            "ifi/1234/status?_time=[now(-1ms)..]"
        );
        // Zenoh reads it back as the key and the parameter the gateway looks for.
        let selector = zenoh::query::Selector::try_from(time_selector(key, Duration::from_secs(5)))
            .expect("a selector");
        assert_eq!(selector.key_expr().as_str(), key);
        assert_eq!(selector.parameters().get("_time"), Some("[now(-5000ms)..]"));
    }

    #[test]
    fn a_blocking_receive_times_out_on_an_open_empty_queue() {
        let q: Queue<u64> = Queue::default();
        assert_eq!(q.try_pop(), Err(TryRecvError::Empty));
        assert_eq!(
            q.blocking_pop(Some(Duration::from_millis(1))),
            Err(RecvTimeoutError::Timeout)
        );
    }
}
