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

/// What a concrete telemetry key names: `<prefix>/<team>/<kind>`, the team strict decimal
/// 0-4095 as the gateway writes it.
fn parse_frame_key(prefix: &str, key: &str) -> Option<(u16, Kind)> {
    let rest = key.strip_prefix(prefix)?.strip_prefix('/')?;
    let (team, kind) = rest.split_once('/')?;
    let kind = Kind::parse(kind).filter(|k| *k != Kind::Health)?;
    let strict = !team.is_empty()
        && team.bytes().all(|b| b.is_ascii_digit())
        && (team == "0" || !team.starts_with('0'));
    let team: u16 = team.parse().ok().filter(|t| strict && *t <= 4095)?;
    Some((team, kind))
}

/// The gateway name in `<prefix>/gateway/<name>/health`.
fn parse_health_key<'a>(prefix: &str, key: &'a str) -> Option<&'a str> {
    let rest = key.strip_prefix(prefix)?.strip_prefix("/gateway/")?;
    let name = rest.strip_suffix("/health")?;
    (!name.is_empty() && !name.contains('/')).then_some(name)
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
        let prefix = self.prefix.clone();
        let on_sample = move |sample: Sample| {
            // Checked as if the network lied: the payload must be what the gateway would
            // have sent under this very key; anything else is counted, never delivered.
            let Some((team, kind)) = parse_frame_key(&prefix, sample.key_expr().as_str()) else {
                stats.errors.fetch_add(1, Ordering::Relaxed);
                return;
            };
            if topic == Topic::AnyFrame && !matches!(kind, Kind::Frame(_)) {
                return;
            }
            let payload = sample.payload().to_bytes();
            match Message::from_msgpack_for_key(&payload, kind, Some(team), None) {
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

    /// The current value of a frame kind for a team, by query. Replies that are not what
    /// the gateway would have sent under that key are skipped: the first valid one wins.
    pub async fn latest(&self, kind: FrameKind, team: u16) -> Result<Option<Message>, Error> {
        let key = format!("{}/{}/{}", self.prefix, team, kind.as_str());
        Ok(self
            .query(&key, Kind::Frame(kind))
            .await?
            .into_iter()
            .next())
    }

    /// The latest health message of a gateway (`"*"` for any); invalid replies are skipped.
    pub async fn health(&self, name: &str) -> Result<Option<Health>, Error> {
        let key = format!("{}/gateway/{}/health", self.prefix, name);
        Ok(self.healths(&key).await?.into_iter().next())
    }

    async fn healths(&self, key: &str) -> Result<Vec<Health>, Error> {
        Ok(self
            .query(key, Kind::Health)
            .await?
            .into_iter()
            .filter_map(|m| match m {
                Message::Health(h) => Some(*h),
                _ => None,
            })
            .collect())
    }

    /// Every valid reply, each checked against the key it came under. Zenoh's default
    /// consolidation keeps one reply per key, so any session's answer could hide the
    /// gateway's: take them all.
    async fn query(&self, key: &str, kind: Kind) -> Result<Vec<Message>, Error> {
        let replies = self
            .session
            .get(key)
            .consolidation(zenoh::query::ConsolidationMode::None)
            .timeout(QUERY_TIMEOUT)
            .await
            .map_err(zerr("get"))?;
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            let Ok(sample) = reply.result() else { continue };
            let key = sample.key_expr().as_str();
            let payload = sample.payload().to_bytes();
            let msg = if kind == Kind::Health {
                parse_health_key(&self.prefix, key).and_then(|name| {
                    Message::from_msgpack_for_key(&payload, kind, None, Some(name)).ok()
                })
            } else {
                parse_frame_key(&self.prefix, key)
                    .filter(|(_, k)| *k == kind)
                    .and_then(|(team, _)| {
                        Message::from_msgpack_for_key(&payload, kind, Some(team), None).ok()
                    })
            };
            out.extend(msg);
        }
        Ok(out)
    }

    /// Names of the gateways alive now: a liveliness token and a valid health answer under
    /// the same name (a token alone is anyone's to declare).
    pub async fn gateways(&self) -> Result<Vec<String>, Error> {
        let answered: Vec<String> = self
            .healths(&format!("{}/gateway/*/health", self.prefix))
            .await?
            .into_iter()
            .map(|h| h.name)
            .collect();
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
        names.retain(|n| answered.contains(n));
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
