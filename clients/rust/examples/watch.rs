//! The Rust twin of `ifi-watch --json`: prints every message as a JSON line.
//!
//!     cargo run --example watch -- --connect tcp/127.0.0.1:7447 [--team N]
//!         [--frames oi|legacy|extended|status|raw|*] [--count N] [--mode client|peer]
//!         [--listen EP] [--no-multicast] [--zenoh-config FILE] [--prefix P] [--no-history]
//!         [--gateway NAME]   (accept only that gateway's Zenoh session)
//!
//! One-shot queries instead of a subscription, each printing one JSON line:
//!     --gateways                  the names of the gateways alive now
//!     --health NAME               a gateway's latest health message
//!     --latest KIND --team N      the current value of a frame kind

use std::io::Write;
use std::process::ExitCode;

use ifi_client::{Client, ClientOptions, FrameKind, Message, Topic};

struct Args {
    opts: ClientOptions,
    team: Option<u16>,
    topic: Topic,
    count: u64,
    history: bool,
    query: Option<Query>,
}

enum Query {
    Gateways,
    Health(String),
    Latest(FrameKind),
}

fn parse() -> Result<Args, String> {
    let mut a = Args {
        opts: ClientOptions::default(),
        team: None,
        topic: Topic::AnyFrame,
        count: 0,
        history: true,
        query: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = |name: &str| it.next().ok_or(format!("{name} needs a value"));
        match flag.as_str() {
            "--connect" => a.opts.connect.push(value("--connect")?),
            "--listen" => a.opts.listen.push(value("--listen")?),
            "--mode" => a.opts.mode = Some(value("--mode")?),
            "--no-multicast" => a.opts.multicast = Some(false),
            "--zenoh-config" => a.opts.config_file = Some(value("--zenoh-config")?.into()),
            "--prefix" => a.opts.prefix = Some(value("--prefix")?),
            "--gateway" => a.opts.gateway = Some(value("--gateway")?),
            "--no-history" => a.history = false,
            "--team" => {
                let v = value("--team")?;
                if v != "*" {
                    a.team = Some(
                        v.parse()
                            .map_err(|_| format!("--team: not a number: {v}"))?,
                    );
                }
            }
            "--frames" => {
                let v = value("--frames")?;
                a.topic = Topic::parse(&v).ok_or(format!("--frames: unknown kind {v}"))?;
            }
            "--count" => {
                let v = value("--count")?;
                a.count = v
                    .parse()
                    .map_err(|_| format!("--count: not a number: {v}"))?;
            }
            "--gateways" => a.query = Some(Query::Gateways),
            "--health" => a.query = Some(Query::Health(value("--health")?)),
            "--latest" => {
                let v = value("--latest")?;
                let kind = FrameKind::parse(&v).ok_or(format!("--latest: unknown kind {v}"))?;
                a.query = Some(Query::Latest(kind));
            }
            other => return Err(format!("unknown option {other}")),
        }
    }
    Ok(a)
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
pub async fn main() -> ExitCode {
    let args = match parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("watch: error: {e}");
            return ExitCode::from(2);
        }
    };
    let client = match Client::open(args.opts).await {
        Ok(c) => c,
        Err(e) => {
            eprintln!("watch: error: {e}");
            return ExitCode::from(2);
        }
    };
    if let Some(query) = args.query {
        let out = match query {
            Query::Gateways => client
                .gateways()
                .await
                .map(|names| serde_json::json!(names)),
            Query::Health(name) => client.health(&name).await.map(|h| {
                h.map_or(serde_json::Value::Null, |h| {
                    Message::Health(Box::new(h)).to_json()
                })
            }),
            Query::Latest(kind) => match args.team {
                Some(team) => client
                    .latest(kind, team)
                    .await
                    .map(|m| m.map_or(serde_json::Value::Null, |m| m.to_json())),
                None => {
                    eprintln!("watch: error: --latest needs --team");
                    return ExitCode::from(2);
                }
            },
        };
        let _ = client.close().await;
        return match out {
            Ok(v) => {
                println!("{v}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("watch: error: {e}");
                ExitCode::FAILURE
            }
        };
    }
    let mut sub = match client.subscribe(args.topic, args.team, args.history).await {
        Ok(s) => s,
        Err(e) => {
            eprintln!("watch: error: {e}");
            return ExitCode::from(2);
        }
    };
    eprintln!("watch: subscribed");
    let stdout = std::io::stdout();
    let mut n = 0;
    loop {
        tokio::select! {
            msg = sub.recv() => {
                let Some(msg) = msg else { break };
                let mut out = stdout.lock();
                if writeln!(out, "{}", msg.to_json()).and_then(|_| out.flush()).is_err() {
                    break; // the reader went away
                }
                n += 1;
                if args.count > 0 && n >= args.count {
                    break;
                }
            }
            _ = tokio::signal::ctrl_c() => break,
        }
    }
    drop(sub);
    let _ = client.close().await;
    ExitCode::SUCCESS
}
