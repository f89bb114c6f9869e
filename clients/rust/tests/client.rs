//! The Zenoh client against in-process sessions on loopback (TCP on a free port, multicast
//! scouting off): a router, a stand-in gateway publishing as the gateway does (advanced
//! publishers with a one-sample cache, health, a liveliness token), and an impostor. Covers
//! history on every kind, the team's map under a wildcard, a payload under another team's key,
//! and pinning to one gateway.
#![cfg(feature = "client")]

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures::StreamExt;
use ifi_client::protocol::layout::{CTRL_A_OFFSET, CTRL_B_OFFSET, CTRL_C_OFFSET};
use ifi_client::{
    decode_packet, hex_to_bytes, Client, ClientOptions, DecodeOptions, Error, Frame, FrameKind,
    KeyError, Message, RawPacket, RecvTimeoutError, Source, StatusFrame, TeamMap, Topic,
    TryRecvError,
};
use zenoh::{Session, Wait};
use zenoh_ext::{AdvancedPublisher, AdvancedPublisherBuilderExt, CacheConfig};

const TEAM: u16 = 1234;
const WAIT: Duration = Duration::from_secs(20);

fn free_port() -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("a free port");
    listener.local_addr().expect("its address").port()
}

fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

async fn session(mode: &str, port: u16, timestamps: bool) -> Session {
    let mut c = zenoh::Config::default();
    let key = if mode == "router" {
        "listen"
    } else {
        "connect"
    };
    for (k, v) in [
        ("mode", format!("{mode:?}")),
        (
            &format!("{key}/endpoints"),
            format!("[{:?}]", endpoint(port)),
        ),
        ("scouting/multicast/enabled", "false".into()),
        ("timestamping/enabled", timestamps.to_string()),
    ] {
        c.insert_json5(k, &v).expect("a valid setting");
    }
    zenoh::open(c).await.expect("a session")
}

/// A packet of `kind` for `team`, decoded as the gateway would publish it.
fn frame(kind: FrameKind, team: u16, seq: u64) -> Frame {
    let mut raw = [0u8; 26];
    raw[0] = 0xFF;
    raw[1] = 0xFF;
    raw[CTRL_A_OFFSET] = (team >> 8) as u8;
    raw[CTRL_B_OFFSET] = team as u8;
    if matches!(kind, FrameKind::Extended | FrameKind::Status) {
        raw[CTRL_A_OFFSET] |= 0x10;
    }
    if kind == FrameKind::Status {
        raw[CTRL_C_OFFSET] |= 0x80;
    }
    let source = if kind == FrameKind::Oi {
        Source::Oi
    } else {
        Source::Rc
    };
    let opts = DecodeOptions::default()
        .seq(seq)
        .rx_time_ns(1_700_000_000_000_000_000 + seq);
    decode_packet(&raw, source, opts).expect("a frame")
}

fn raw_packet(f: &Frame) -> Message {
    Message::Raw(RawPacket::from_frame(f))
}

mod common;

fn vectors() -> PathBuf {
    common::repo_data("schemas/vectors").expect("checked by the test")
}

/// The first health vector: a valid health message and its gateway's name.
fn health() -> (String, Vec<u8>) {
    let text = std::fs::read_to_string(vectors().join("health.json")).expect("health vectors");
    let doc: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    let case = &doc["cases"][0];
    let name = case["message"]["name"]
        .as_str()
        .expect("a name")
        .to_string();
    let payload = hex_to_bytes(case["msgpack"].as_str().expect("hex")).expect("hex");
    (name, payload)
}

/// A team map's msgpack form, from the map vectors.
fn team_map() -> Vec<u8> {
    valid_map(0)
}

/// The msgpack form of the map vectors' `i`th valid map.
fn valid_map(i: usize) -> Vec<u8> {
    let text = std::fs::read_to_string(vectors().join("map.json")).expect("map vectors");
    let doc: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    hex_to_bytes(doc["valid"][i]["msgpack"].as_str().expect("hex")).expect("hex")
}

async fn publisher(s: &Session, key: String) -> AdvancedPublisher<'static> {
    s.declare_publisher(key)
        .encoding("application/msgpack")
        .cache(CacheConfig::default().max_samples(1))
        .publisher_detection()
        .await
        .expect("a publisher")
}

/// Waits, bounded, until `done` holds.
async fn until(what: &str, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + WAIT;
    while !done() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// A router, and a gateway on it that has published one frame of every kind, the raw packet
/// of each, and the team's map, all cached.
struct Net {
    port: u16,
    _router: Session,
    gateway: Session,
    _publishers: Vec<AdvancedPublisher<'static>>,
    latest: Latest,
    _queryable: zenoh::query::Queryable<()>,
    frames: Vec<Frame>,
}

type Latest = Arc<Mutex<BTreeMap<String, Vec<u8>>>>;

impl Net {
    /// Publishes through a cached publisher and keeps the value for queries.
    async fn publish(&mut self, key: String, payload: Vec<u8>) {
        let p = publisher(&self.gateway, key.clone()).await;
        p.put(payload.clone()).await.expect("a put");
        self._publishers.push(p);
        self.latest.lock().unwrap().insert(key, payload);
    }
}

async fn net() -> Net {
    let port = free_port();
    let router = session("router", port, true).await;
    let gateway = session("client", port, true).await;
    let latest = Latest::default();
    let answers = latest.clone();
    let queryable = gateway
        .declare_queryable("ifi/**")
        .callback(move |query| {
            let wanted: &zenoh::key_expr::KeyExpr = query.key_expr();
            for (key, payload) in answers.lock().unwrap().iter() {
                let key = zenoh::key_expr::KeyExpr::try_from(key.as_str()).expect("a key");
                if wanted.intersects(&key) {
                    let _ = query.reply(key, payload.clone()).wait();
                }
            }
        })
        .await
        .expect("a queryable");
    let mut net = Net {
        port,
        _router: router,
        gateway,
        _publishers: Vec::new(),
        latest,
        _queryable: queryable,
        frames: Vec::new(),
    };
    for (i, kind) in FrameKind::ALL.into_iter().enumerate() {
        let f = frame(kind, TEAM, i as u64);
        net.publish(format!("ifi/{TEAM}/{}", kind.as_str()), f.to_msgpack())
            .await;
        net.frames.push(f);
    }
    let raw = raw_packet(&net.frames[3]).to_msgpack();
    net.publish(format!("ifi/{TEAM}/raw"), raw).await;
    net.publish(format!("ifi/{TEAM}/map"), team_map()).await;
    net
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn history_on_every_kind_joins_without_an_error_and_the_map_is_not_one() {
    need!("schemas/vectors");
    let net = net().await;
    let client = Client::open(ClientOptions::client(&endpoint(net.port)))
        .await
        .expect("a client");
    let want = |topic: Topic| -> Vec<Message> {
        match topic {
            Topic::AnyFrame => net.frames.iter().cloned().map(Message::Frame).collect(),
            Topic::Raw => vec![raw_packet(&net.frames[3])],
            _ => net
                .frames
                .iter()
                .filter(|f| Topic::parse(f.kind().as_str()) == Some(topic))
                .cloned()
                .map(Message::Frame)
                .collect(),
        }
    };
    for topic in [
        Topic::Oi,
        Topic::Legacy,
        Topic::Extended,
        Topic::Status,
        Topic::AnyFrame,
        Topic::Raw,
    ] {
        let mut sub = client
            .subscribe::<Message>()
            .topic(topic)
            .team(TEAM)
            .await
            .expect("a subscription");
        let mut got = Vec::new();
        for _ in 0..want(topic).len() {
            let msg = tokio::time::timeout(WAIT, sub.recv()).await;
            let msg = msg.unwrap_or_else(|_| panic!("{topic:?}: history, got {got:?}"));
            got.push(msg.expect("open"));
        }
        got.sort_by_key(|m| m.to_json()["seq"].as_u64());
        assert_eq!(got, want(topic), "{topic:?}: the latest of every key");
        // A live frame after joining: by the time it arrives the history query is answered.
        let live = frame(FrameKind::Status, TEAM, 100);
        net.gateway
            .put(format!("ifi/{TEAM}/status"), live.to_msgpack())
            .await
            .expect("a put");
        if matches!(topic, Topic::Status | Topic::AnyFrame) {
            let msg = tokio::time::timeout(WAIT, sub.recv()).await;
            assert_eq!(msg.expect("live").expect("open"), Message::Frame(live));
        }
        assert_eq!(sub.errors(), 0, "{topic:?}: errors after joining");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_callback_subscription_counts_its_errors() {
    need!("schemas/vectors");
    let net = net().await;
    let client = Client::open(ClientOptions::client(&endpoint(net.port)))
        .await
        .expect("a client");
    let (tx, rx) = std::sync::mpsc::channel();
    let tx = Mutex::new(tx);
    let sub = client
        .subscribe::<Frame>()
        .team(TEAM)
        .callback(move |f| {
            let _ = tx.lock().unwrap().send(f);
        })
        .await
        .expect("a subscription");
    let key = format!("ifi/{TEAM}/status");
    let heard = frame(FrameKind::Status, TEAM, 50);
    until("the subscription to hear a live frame", || {
        let _ = net.gateway.put(&key, heard.to_msgpack()).wait();
        std::iter::from_fn(|| rx.try_recv().ok()).any(|f| f == heard)
    })
    .await;
    // Another team's frame under this team's key: refused, and counted; then a valid one.
    let other = frame(FrameKind::Status, 99, 51);
    let after = frame(FrameKind::Status, TEAM, 52);
    for f in [&other, &after] {
        net.gateway.put(&key, f.to_msgpack()).await.expect("a put");
    }
    until("the frame after it", || {
        std::iter::from_fn(|| rx.try_recv().ok()).any(|f| f == after)
    })
    .await;
    assert_eq!(sub.errors(), 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_payload_under_another_teams_key_is_counted_not_delivered() {
    need!("schemas/vectors");
    let net = net().await;
    let client = Client::open(ClientOptions::client(&endpoint(net.port)))
        .await
        .expect("a client");
    let mut sub = client
        .subscribe::<StatusFrame>()
        .team(TEAM)
        .history(false)
        .await
        .expect("a subscription");
    let key = format!("ifi/{TEAM}/status");
    // Undeclared keys reach a late subscription only once routing has it: send until it does.
    let good = frame(FrameKind::Status, TEAM, 50);
    let deadline = Instant::now() + WAIT;
    let first = loop {
        net.gateway
            .put(&key, good.to_msgpack())
            .await
            .expect("a put");
        if let Ok(Some(m)) = tokio::time::timeout(Duration::from_millis(200), sub.recv()).await {
            break m;
        }
        assert!(
            Instant::now() < deadline,
            "the subscription never heard the gateway"
        );
    };
    let good = StatusFrame::try_from(good).expect("a status frame");
    assert_eq!(first, good);
    let wrong_team = frame(FrameKind::Status, 4000, 51);
    let not_status = frame(FrameKind::Legacy, TEAM, 52);
    let after = frame(FrameKind::Status, TEAM, 53);
    for f in [&wrong_team, &not_status, &after] {
        net.gateway.put(&key, f.to_msgpack()).await.expect("a put");
    }
    let mut next = tokio::time::timeout(WAIT, sub.recv())
        .await
        .expect("a frame");
    while next.as_ref() == Some(&good) {
        next = tokio::time::timeout(WAIT, sub.recv())
            .await
            .expect("a frame");
    }
    assert_eq!(next.map(Frame::from), Some(after), "only the valid frame");
    assert_eq!(sub.errors(), 2, "the other team's and the other kind's");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pinned_to_a_gateway_the_client_refuses_another_sessions_samples() {
    need!("schemas/vectors");
    let mut net = net().await;
    let (name, health) = health();
    net.publish(format!("ifi/gateway/{name}/health"), health)
        .await;
    let _token = net
        .gateway
        .liveliness()
        .declare_token(format!("ifi/gateway/{name}"))
        .await
        .expect("a token");
    let impostor = session("client", net.port, true).await;
    let opts = ClientOptions::client(&endpoint(net.port)).gateway(&name);
    let client = Client::open(opts).await.expect("a client");
    let mut sub = client
        .subscribe::<Frame>()
        .team(TEAM)
        .await
        .expect("a subscription");
    let mut cached = Vec::new();
    while cached.len() < 4 {
        let f = tokio::time::timeout(WAIT, sub.recv())
            .await
            .expect("history");
        cached.push(f.expect("open"));
    }
    cached.sort_by_key(Frame::seq);
    assert_eq!(cached, net.frames, "the pinned gateway's cache");
    let key = format!("ifi/{TEAM}/status");
    let forged = frame(FrameKind::Status, TEAM, 60);
    let genuine = frame(FrameKind::Status, TEAM, 61);
    let rejected = client.rejected();
    impostor
        .put(&key, forged.to_msgpack())
        .await
        .expect("a put");
    until("the impostor's frame to be refused", || {
        client.rejected() > rejected
    })
    .await;
    net.gateway
        .put(&key, genuine.to_msgpack())
        .await
        .expect("a put");
    let next = tokio::time::timeout(WAIT, sub.recv())
        .await
        .expect("a frame");
    assert_eq!(next, Some(genuine), "the pinned gateway's only");
    assert_eq!(sub.errors(), 0);
    assert_eq!(client.gateways().await.expect("gateways"), [name]);
}

/// Another session serves its own valid map of the team, from a cache and a queryable, as
/// the gateway serves its own: `map` takes the gateway's, pinned and unpinned, and refuses
/// the forged one.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_forged_map_is_refused_pinned_and_unpinned_and_the_gateways_is_taken() {
    need!("schemas/vectors");
    let mut net = net().await;
    let (name, health) = health();
    net.publish(format!("ifi/gateway/{name}/health"), health)
        .await;
    let forged = valid_map(2);
    assert_ne!(forged, team_map(), "two maps told apart");
    let genuine = TeamMap::from_msgpack(&team_map()).expect("a map");
    let forger = session("client", net.port, true).await;
    let key = format!("ifi/{TEAM}/map");
    let cache = publisher(&forger, key.clone()).await;
    cache.put(forged.clone()).await.expect("a put");
    let (answer, answer_key) = (forged.clone(), key.clone());
    let _forged_queryable = forger
        .declare_queryable(&key)
        .callback(move |query| {
            let _ = query.reply(&answer_key, answer.clone()).wait();
        })
        .await
        .expect("a queryable");

    let unpinned = Client::open(ClientOptions::client(&endpoint(net.port)))
        .await
        .expect("a client");
    for _ in 0..3 {
        let conflicts = unpinned.conflicts();
        let map = unpinned.map(TEAM).await.expect("a query");
        assert_eq!(
            map.as_ref(),
            Some(&genuine),
            "unpinned: the frames' session's map"
        );
        assert!(
            unpinned.conflicts() > conflicts,
            "the forged map is counted"
        );
    }

    let opts = ClientOptions::client(&endpoint(net.port)).gateway(&name);
    let pinned = Client::open(opts).await.expect("a client");
    for _ in 0..3 {
        let rejected = pinned.rejected();
        let map = pinned.map(TEAM).await.expect("a query");
        assert_eq!(map.as_ref(), Some(&genuine), "pinned: the gateway's map");
        assert!(
            pinned.rejected() > rejected,
            "the forged map is refused by the pin"
        );
    }

    // With no gateway's map to take, the forged one is still refused, not taken instead.
    net.latest.lock().unwrap().remove(&key);
    net._publishers.clear();
    assert_eq!(unpinned.map(TEAM).await.expect("a query"), None);
    assert_eq!(pinned.map(TEAM).await.expect("a query"), None);
}

/// Another session fills the map keys of 200 other teams from caches (the attack that fills
/// a client's table of teams' maps): `map(TEAM)` still takes the gateway's, pinned and
/// unpinned, since each call asks for one team and keeps no table another team can fill.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn caches_of_other_teams_maps_do_not_crowd_out_the_gateways() {
    need!("schemas/vectors");
    let mut net = net().await;
    let (name, health) = health();
    net.publish(format!("ifi/gateway/{name}/health"), health)
        .await;
    let genuine = TeamMap::from_msgpack(&team_map()).expect("a map");
    let filler = session("client", net.port, true).await;
    let mut caches = Vec::new();
    for team in (0..4096u16).filter(|t| *t != TEAM).take(200) {
        let cache = publisher(&filler, format!("ifi/{team}/map")).await;
        cache.put(valid_map(2)).await.expect("a put");
        caches.push(cache);
    }
    let unpinned = Client::open(ClientOptions::client(&endpoint(net.port)))
        .await
        .expect("a client");
    let opts = ClientOptions::client(&endpoint(net.port)).gateway(&name);
    let pinned = Client::open(opts).await.expect("a client");
    for _ in 0..3 {
        assert_eq!(
            unpinned.map(TEAM).await.expect("a query").as_ref(),
            Some(&genuine)
        );
        assert_eq!(
            pinned.map(TEAM).await.expect("a query").as_ref(),
            Some(&genuine)
        );
    }
    drop(caches);
}

/// A new unpinned client, and its history of `kind` for `team` over the last minute.
async fn history_of(net: &Net, kind: FrameKind, team: u16) -> (Client, Result<Vec<Frame>, Error>) {
    let client = Client::open(ClientOptions::client(&endpoint(net.port)))
        .await
        .expect("a client");
    let got = client.history(kind, team, Duration::from_secs(60)).await;
    (client, got)
}

/// A stand-in for the gateway's history: a queryable that answers a query with a `_time`
/// range with every frame it keeps (out of order, with another team's frame and a payload
/// that is no frame among them), and one without with the latest only.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn history_returns_every_valid_frame_in_range_oldest_first() {
    need!("schemas/vectors");
    let net = net().await;
    const OTHER: u16 = 321;
    let key = format!("ifi/{OTHER}/legacy");
    let kept: Vec<Frame> = [5, 3, 4]
        .into_iter()
        .map(|seq| frame(FrameKind::Legacy, OTHER, seq))
        .collect();
    let mut answers: Vec<Vec<u8>> = kept.iter().map(Frame::to_msgpack).collect();
    answers.push(frame(FrameKind::Legacy, 99, 6).to_msgpack());
    answers.push(b"not a frame".to_vec());
    let ranges = Arc::new(Mutex::new(Vec::new()));
    let (seen, answer_key) = (ranges.clone(), key.clone());
    let _history = net
        .gateway
        .declare_queryable(&key)
        .callback(move |query| {
            let range = query.parameters().get("_time").map(str::to_string);
            let replies = if range.is_some() {
                &answers[..]
            } else {
                &answers[..1]
            };
            seen.lock().unwrap().push(range);
            for payload in replies {
                let _ = query.reply(&answer_key, payload.clone()).wait();
            }
        })
        .await
        .expect("a queryable");
    let (client, got) = history_of(&net, FrameKind::Legacy, OTHER).await;
    let got = got.expect("a query");
    let mut want = kept.clone();
    want.sort_by_key(Frame::seq);
    assert_eq!(got, want, "every valid frame, oldest first");
    assert_eq!(
        ranges.lock().unwrap().as_slice(),
        [Some("[now(-60000ms)..]".to_string())]
    );

    // Without a range the same queryable answers the latest only, as the gateway does.
    let latest = client
        .latest(FrameKind::Legacy, OTHER)
        .await
        .expect("a query");
    assert_eq!(latest, Some(kept[0].clone()));
    assert_eq!(ranges.lock().unwrap().last(), Some(&None));
}

/// Another session answers a history query with more frames of its own: unpinned, the
/// client keeps the history of the session the team's latest frames come from, and counts
/// the other as a conflict, where it used to mix the two.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn history_is_the_speakers_not_a_louder_sessions() {
    need!("schemas/vectors");
    let mut net = net().await;
    const TEAM_F: u16 = 777;
    let key = format!("ifi/{TEAM_F}/status");
    let genuine = frame(FrameKind::Status, TEAM_F, 1);
    // The stand-in gateway answers every query on the key, with or without a range.
    net.publish(key.clone(), genuine.to_msgpack()).await;
    let forger = session("client", net.port, true).await;
    let forged: Vec<Vec<u8>> = (10..13)
        .map(|seq| frame(FrameKind::Status, TEAM_F, seq).to_msgpack())
        .collect();
    let answer_key = key.clone();
    let _louder = forger
        .declare_queryable(&key)
        .callback(move |query| {
            if query.parameters().get("_time").is_some() {
                for payload in &forged {
                    let _ = query.reply(&answer_key, payload.clone()).wait();
                }
            }
        })
        .await
        .expect("a queryable");
    let (client, got) = history_of(&net, FrameKind::Status, TEAM_F).await;
    let got = got.expect("a query");
    assert_eq!(got, vec![genuine], "the speaker's history alone");
    assert_eq!(client.conflicts(), 1);
}

/// A gateway whose reply budget is spent answers a history query with an error reply: the
/// client says so (the reason cut short and without terminal controls), not an empty history.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_refused_history_query_is_an_error_with_the_gateways_reason() {
    need!("schemas/vectors");
    let net = net().await;
    const BUSY: u16 = 654;
    let reason = format!(
        "busy: retry later\x1b]0;pwned\x07\u{202e}{}",
        "x".repeat(500)
    );
    let _history = net
        .gateway
        .declare_queryable(format!("ifi/{BUSY}/status"))
        .callback(move |query| {
            let _ = query.reply_err(reason.clone()).wait();
        })
        .await
        .expect("a queryable");
    let err = history_of(&net, FrameKind::Status, BUSY)
        .await
        .1
        .expect_err("a refusal");
    let Error::Refused { key, reason } = &err else {
        panic!("not a refusal: {err}");
    };
    assert_eq!(key, &format!("ifi/{BUSY}/status"));
    assert!(
        reason.starts_with("busy: retry later?]0;pwned??x"),
        "{reason}"
    );
    assert_eq!(reason.chars().count(), 300);
    assert!(err.to_string().starts_with(&format!(
        "the gateway refused the history query for ifi/{BUSY}/status: busy"
    )));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn typed_subscriptions_receive_every_way_and_check_their_team() {
    need!("schemas/vectors");
    let net = net().await;
    let client = Client::open(ClientOptions::client(&endpoint(net.port)))
        .await
        .expect("a client");
    let status = StatusFrame::try_from(net.frames[3].clone()).expect("a status frame");
    let err = client.subscribe::<StatusFrame>().team(5000).await.err();
    assert!(
        matches!(err, Some(Error::Key(KeyError::Team { team: 5000 }))),
        "{err:?}"
    );

    let mut sub = client
        .subscribe::<StatusFrame>()
        .team(TEAM)
        .await
        .expect("a subscription");
    let first = sub.recv_timeout(WAIT).await.expect("history");
    assert_eq!(first.main_battery_volts, status.main_battery_volts);
    assert_eq!(first, status);
    assert_eq!(sub.try_recv(), Err(TryRecvError::Empty));
    assert_eq!(
        sub.recv_timeout(Duration::from_millis(50)).await,
        Err(RecvTimeoutError::Timeout)
    );

    let mut raw = client
        .subscribe::<RawPacket>()
        .team(TEAM)
        .await
        .expect("a subscription")
        .into_stream();
    let packet = tokio::time::timeout(WAIT, raw.next())
        .await
        .expect("history");
    assert_eq!(packet.map(Message::from), Some(raw_packet(&net.frames[3])));
    assert_eq!((raw.errors(), raw.dropped()), (0, 0));

    // Without an async runtime: open, declare and receive on a plain thread.
    let ep = endpoint(net.port);
    let want = status.clone();
    std::thread::spawn(move || {
        let client = Client::open_blocking(ClientOptions::client(&ep)).expect("a client");
        let mut sub = client
            .subscribe::<StatusFrame>()
            .team(TEAM)
            .wait()
            .expect("a subscription");
        assert_eq!(sub.blocking_recv_timeout(WAIT), Ok(want.clone()));
        assert_eq!(
            sub.blocking_recv_timeout(Duration::from_millis(50)),
            Err(RecvTimeoutError::Timeout)
        );
    })
    .join()
    .expect("the blocking client");

    client.close().await.expect("closed");
    assert_eq!(sub.recv_timeout(WAIT).await, Err(RecvTimeoutError::Closed));
    assert_eq!(sub.try_recv(), Err(TryRecvError::Closed));
}
