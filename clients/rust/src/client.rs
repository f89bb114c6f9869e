//! A Zenoh session to one or more gateways, with typed subscriptions.
//!
//! Subscriptions with `history` use zenoh-ext's AdvancedSubscriber: the gateway's cache hands
//! over the latest message of every matching key the moment you join, and gateways that start
//! later are found by themselves. Messages are decoded on Zenoh's thread and handed over
//! through a bounded channel; a subscriber that falls behind loses the newest messages (and
//! counts them) rather than slowing Zenoh down.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::mpsc;
use zenoh::sample::Sample;
use zenoh_ext::{AdvancedSubscriberBuilderExt, HistoryConfig};

use crate::messages::{FrameKind, Health, Kind, Message};
use crate::names::TeamMap;
use crate::Error;

const QUEUE: usize = 1024;
const QUERY_TIMEOUT: Duration = Duration::from_secs(2);

/// The session options every ifi tool takes.
#[derive(Debug, Clone, Default)]
pub struct ClientOptions {
    /// "peer", "client" or "router"; None: the config file's, else peer.
    pub mode: Option<String>,
    pub connect: Vec<String>,
    pub listen: Vec<String>,
    /// Multicast scouting; None: the config file's, else Zenoh's default (on).
    pub multicast: Option<bool>,
    /// A Zenoh config file (JSON5/YAML) for TLS, user/password, access control.
    pub config_file: Option<PathBuf>,
    /// The gateways' `--prefix` (default "ifi").
    pub prefix: Option<String>,
}

impl ClientOptions {
    /// Client mode through one router or gateway endpoint, multicast scouting off.
    pub fn client(endpoint: &str) -> Self {
        ClientOptions {
            mode: Some("client".into()),
            connect: vec![endpoint.into()],
            multicast: Some(false),
            ..Default::default()
        }
    }

    pub fn to_config(&self) -> Result<zenoh::Config, Error> {
        let cfg_err = |e: zenoh::Error| Error::Config {
            reason: e.to_string(),
        };
        let mut c = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path).map_err(cfg_err)?,
            None => zenoh::Config::default(),
        };
        if self.mode.is_some() || self.config_file.is_none() {
            let mode = self.mode.clone().unwrap_or_else(|| "peer".into());
            c.insert_json5("mode", &json(&mode)).map_err(cfg_err)?;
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

/// What to subscribe to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    Oi,
    Legacy,
    Extended,
    Status,
    /// Every frame kind (not raw).
    AnyFrame,
    /// `<prefix>/<team>/raw`: every accepted packet.
    Raw,
}

impl Topic {
    fn chunk(self) -> &'static str {
        match self {
            Topic::Oi => "oi",
            Topic::Legacy => "legacy",
            Topic::Extended => "extended",
            Topic::Status => "status",
            Topic::AnyFrame => "*",
            Topic::Raw => "raw",
        }
    }

    pub fn parse(s: &str) -> Option<Topic> {
        Some(match s {
            "oi" => Topic::Oi,
            "legacy" => Topic::Legacy,
            "extended" => Topic::Extended,
            "status" => Topic::Status,
            "*" => Topic::AnyFrame,
            "raw" => Topic::Raw,
            _ => return None,
        })
    }
}

/// Held only so that dropping it undeclares the subscriber.
#[allow(dead_code)]
enum Handle {
    Advanced(zenoh_ext::AdvancedSubscriber<()>),
    Plain(zenoh::pubsub::Subscriber<()>),
}

/// A live subscription; `recv().await` yields typed messages in arrival order.
pub struct Subscription {
    rx: mpsc::Receiver<Message>,
    stats: Arc<SubStats>,
    _handle: Handle,
}

#[derive(Default)]
struct SubStats {
    dropped: AtomicU64,
    errors: AtomicU64,
}

impl Subscription {
    /// The next message; None once the session is closed.
    pub async fn recv(&mut self) -> Option<Message> {
        self.rx.recv().await
    }

    /// The next message within `timeout`, if any.
    pub async fn recv_timeout(&mut self, timeout: Duration) -> Option<Message> {
        tokio::time::timeout(timeout, self.rx.recv())
            .await
            .ok()
            .flatten()
    }

    /// The subscription as an async stream of messages.
    pub fn into_stream(self) -> impl futures::Stream<Item = Message> {
        futures::stream::unfold(self, |mut sub| async move {
            let msg = sub.recv().await?;
            Some((msg, sub))
        })
    }

    /// Messages lost because the receiver fell more than 1024 behind.
    pub fn dropped(&self) -> u64 {
        self.stats.dropped.load(Ordering::Relaxed)
    }

    /// Payloads that did not decode as the message their key promises.
    pub fn errors(&self) -> u64 {
        self.stats.errors.load(Ordering::Relaxed)
    }
}

/// A Zenoh session to ifi-gateways.
pub struct Client {
    session: zenoh::Session,
    prefix: String,
}

fn zerr(op: &'static str) -> impl Fn(zenoh::Error) -> Error {
    move |e| Error::Zenoh {
        op,
        reason: e.to_string(),
    }
}

/// The kind a key carries: the last chunk of `<prefix>/<team>/<kind>`.
fn kind_of(key: &str) -> Option<Kind> {
    Kind::parse(key.rsplit('/').next()?)
}

impl Client {
    /// Open a session. A client whose router is down fails at once; retry if you need to.
    pub async fn open(opts: ClientOptions) -> Result<Client, Error> {
        let config = opts.to_config()?;
        let session = zenoh::open(config).await.map_err(zerr("open"))?;
        let prefix = opts.prefix.unwrap_or_else(|| "ifi".into());
        Ok(Client {
            session,
            prefix: prefix.trim_matches('/').to_string(),
        })
    }

    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// The key expression of a topic for one team or all.
    pub fn key(&self, topic: Topic, team: Option<u16>) -> String {
        let team = team.map_or_else(|| "*".to_string(), |t| t.to_string());
        format!("{}/{}/{}", self.prefix, team, topic.chunk())
    }

    /// Typed messages of a topic, through the returned Subscription.
    pub async fn subscribe(
        &self,
        topic: Topic,
        team: Option<u16>,
        history: bool,
    ) -> Result<Subscription, Error> {
        let (tx, rx) = mpsc::channel(QUEUE);
        let stats = Arc::new(SubStats::default());
        let s = stats.clone();
        let handle = self
            .declare(
                topic,
                team,
                history,
                move |msg| {
                    if tx.try_send(msg).is_err() {
                        s.dropped.fetch_add(1, Ordering::Relaxed);
                    }
                },
                stats.clone(),
            )
            .await?;
        Ok(Subscription {
            rx,
            stats,
            _handle: handle,
        })
    }

    /// Typed messages of a topic through a callback, called on a Zenoh thread: keep it short
    /// and never block in it. The subscription lives until the returned guard is dropped.
    pub async fn subscribe_with<F>(
        &self,
        topic: Topic,
        team: Option<u16>,
        history: bool,
        callback: F,
    ) -> Result<CallbackSubscription, Error>
    where
        F: Fn(Message) + Send + Sync + 'static,
    {
        let stats = Arc::new(SubStats::default());
        let handle = self.declare(topic, team, history, callback, stats).await?;
        Ok(CallbackSubscription { _handle: handle })
    }

    async fn declare<F>(
        &self,
        topic: Topic,
        team: Option<u16>,
        history: bool,
        deliver: F,
        stats: Arc<SubStats>,
    ) -> Result<Handle, Error>
    where
        F: Fn(Message) + Send + Sync + 'static,
    {
        let key = self.key(topic, team);
        let on_sample = move |sample: Sample| {
            let Some(kind) = kind_of(sample.key_expr().as_str()) else {
                return;
            };
            if topic == Topic::AnyFrame && !matches!(kind, Kind::Frame(_)) {
                return;
            }
            match Message::from_msgpack(&sample.payload().to_bytes(), kind) {
                Ok(msg) => deliver(msg),
                Err(_) => {
                    stats.errors.fetch_add(1, Ordering::Relaxed);
                }
            }
        };
        let builder = self.session.declare_subscriber(key);
        if history {
            let sub = builder
                .history(
                    HistoryConfig::default()
                        .detect_late_publishers()
                        .max_samples(1),
                )
                .callback(on_sample)
                .await
                .map_err(zerr("subscribe"))?;
            Ok(Handle::Advanced(sub))
        } else {
            let sub = builder
                .callback(on_sample)
                .await
                .map_err(zerr("subscribe"))?;
            Ok(Handle::Plain(sub))
        }
    }

    /// The current value of a frame kind for a team, by query.
    pub async fn latest(&self, kind: FrameKind, team: u16) -> Result<Option<Message>, Error> {
        let key = format!("{}/{}/{}", self.prefix, team, kind.as_str());
        self.query_one(&key, Kind::Frame(kind)).await
    }

    /// The team's map, as its gateway publishes it on `<prefix>/<team>/map` (`serve --map`),
    /// checked as hostile input (size, msgpack, every rule); None if no gateway answered.
    pub async fn map(&self, team: u16) -> Result<Option<TeamMap>, Error> {
        let key = format!("{}/{}/map", self.prefix, team);
        let replies = self
            .session
            .get(&key)
            .timeout(QUERY_TIMEOUT)
            .await
            .map_err(zerr("get"))?;
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                return TeamMap::from_msgpack(&sample.payload().to_bytes())
                    .map(Some)
                    .map_err(Error::Map);
            }
        }
        Ok(None)
    }

    /// The latest health message of a gateway (`"*"` for any).
    pub async fn health(&self, name: &str) -> Result<Option<Health>, Error> {
        let key = format!("{}/gateway/{}/health", self.prefix, name);
        Ok(match self.query_one(&key, Kind::Health).await? {
            Some(Message::Health(h)) => Some(*h),
            _ => None,
        })
    }

    async fn query_one(&self, key: &str, kind: Kind) -> Result<Option<Message>, Error> {
        let replies = self
            .session
            .get(key)
            .timeout(QUERY_TIMEOUT)
            .await
            .map_err(zerr("get"))?;
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                return Message::from_msgpack(&sample.payload().to_bytes(), kind).map(Some);
            }
        }
        Ok(None)
    }

    /// Names of the gateways alive now (from their liveliness tokens).
    pub async fn gateways(&self) -> Result<Vec<String>, Error> {
        let base = format!("{}/gateway/", self.prefix);
        let replies = self
            .session
            .liveliness()
            .get(format!("{base}*"))
            .timeout(QUERY_TIMEOUT)
            .await
            .map_err(zerr("liveliness get"))?;
        let mut names = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                if let Some(name) = sample.key_expr().as_str().strip_prefix(&base) {
                    names.push(name.to_string());
                }
            }
        }
        names.sort();
        names.dedup();
        Ok(names)
    }

    pub async fn close(self) -> Result<(), Error> {
        self.session.close().await.map_err(zerr("close"))
    }
}

/// Keeps a callback subscription alive; drop it to stop.
pub struct CallbackSubscription {
    _handle: Handle,
}
