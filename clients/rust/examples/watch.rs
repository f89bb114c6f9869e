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
//!     --history KIND --team N [--since S]   the gateway's frames of the last S seconds
//!                                 (default 300), oldest first, as one JSON array
//!
//! In client mode a router that is not up yet is waited for (said once on stderr), as the
//! Python tools do; Ctrl-C before `--count` messages arrived exits 130. Every bad argument is
//! one line naming it and what is expected, exit 2.

use std::io::Write;
use std::process::ExitCode;
use std::time::Duration;

use ifi_client::{Client, ClientOptions, Error, FrameKind, Message, SessionMode, Topic};

const USAGE: &str = "\
usage: watch [--mode peer|client|router] [--connect EP]... [--listen EP]... [--no-multicast]
             [--zenoh-config FILE] [--prefix P] [--team N|*] [--frames KIND] [--count N]
             [--no-history] [--gateways | --health NAME | --latest KIND --team N
             | --history KIND --team N [--since S]]

Prints ifi-gateway messages as JSON lines (the Rust twin of `ifi-watch --json`).
  --frames KIND   oi, legacy, extended, status, raw or * (every frame kind; default)
  --count N       stop after N messages (Ctrl-C before that exits 130)
  --no-history    do not ask the gateways' caches for the latest values at start
  --gateways      print the names of the gateways alive now, then exit
  --health NAME   print a gateway's latest health message, then exit
  --latest KIND   print the current value of a frame kind for --team, then exit
  --history KIND  print the gateway's frames of that kind for --team over the last --since
                  seconds (default 300), oldest first, as one JSON array, then exit
In client mode it waits for its router to come up, and says so once.";

const EXIT_USAGE: u8 = 2;
const EXIT_INTERRUPTED: u8 = 130;

struct Args {
    opts: ClientOptions,
    team: Option<u16>,
    topic: Topic,
    count: u64,
    history: bool,
    since: Duration,
    query: Option<Query>,
}

enum Query {
    Gateways,
    Health(String),
    Latest(FrameKind),
    History(FrameKind),
}

/// The arguments, `Ok(None)` for `--help`, or one line naming the bad value.
fn parse() -> Result<Option<Args>, String> {
    let mut a = Args {
        opts: ClientOptions::default(),
        team: None,
        topic: Topic::AnyFrame,
        count: 0,
        history: true,
        since: Duration::from_secs(300),
        query: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = |name: &str| it.next().ok_or(format!("{name} needs a value"));
        match flag.as_str() {
            "-h" | "--help" => return Ok(None),
            "--connect" => a.opts.connect.push(value("--connect")?),
            "--listen" => a.opts.listen.push(value("--listen")?),
            "--mode" => {
                let v = value("--mode")?;
                let bad = |_| format!("--mode must be peer, client or router, not {v:?}");
                a.opts.mode = Some(v.parse().map_err(bad)?);
            }
            "--no-multicast" => a.opts.multicast = Some(false),
            "--zenoh-config" => {
                let v = value("--zenoh-config")?;
                if !std::path::Path::new(&v).is_file() {
                    return Err(format!("--zenoh-config: no such file {v:?}"));
                }
                a.opts.config_file = Some(v.into());
            }
            "--prefix" => a.opts.prefix = Some(value("--prefix")?),
            "--gateway" => a.opts.gateway = Some(value("--gateway")?),
            "--no-history" => a.history = false,
            "--team" => {
                let v = value("--team")?;
                if v != "*" {
                    let bad = || format!("--team must be a team number 0-4095 or *, not {v:?}");
                    let team: u16 = v.parse().map_err(|_| bad())?;
                    if team > 4095 {
                        return Err(bad());
                    }
                    a.team = Some(team);
                }
            }
            "--frames" => {
                let v = value("--frames")?;
                a.topic = v.parse().map_err(|_| {
                    format!("--frames must be oi, legacy, extended, status, raw or *, not {v:?}")
                })?;
            }
            "--count" => {
                let v = value("--count")?;
                a.count = v
                    .parse()
                    .map_err(|_| format!("--count must be a whole number, not {v:?}"))?;
            }
            "--gateways" => a.query = Some(Query::Gateways),
            "--health" => a.query = Some(Query::Health(value("--health")?)),
            "--latest" => {
                let v = value("--latest")?;
                let kind = FrameKind::parse(&v).ok_or(format!(
                    "--latest must be oi, legacy, extended, status or raw, not {v:?}"
                ))?;
                a.query = Some(Query::Latest(kind));
            }
            "--history" => {
                let v = value("--history")?;
                let kind = FrameKind::parse(&v).ok_or(format!(
                    "--history must be oi, legacy, extended or status, not {v:?}"
                ))?;
                a.query = Some(Query::History(kind));
            }
            "--since" => {
                let v = value("--since")?;
                let s: f64 = v
                    .parse()
                    .ok()
                    .filter(|s: &f64| s.is_finite() && *s >= 0.0)
                    .ok_or(format!("--since must be seconds, 0 or more, not {v:?}"))?;
                a.since = Duration::from_secs_f64(s);
            }
            other => return Err(format!("unrecognized argument {other} (see --help)")),
        }
    }
    let client_mode = a.opts.mode == Some(SessionMode::Client);
    if client_mode && a.opts.connect.is_empty() && a.opts.config_file.is_none() {
        return Err("--mode client needs a router's address: add --connect tcp/HOST:7447".into());
    }
    if matches!(a.query, Some(Query::Latest(_))) && a.team.is_none() {
        return Err("--latest needs --team N".into());
    }
    if matches!(a.query, Some(Query::History(_))) && a.team.is_none() {
        return Err("--history needs --team N".into());
    }
    Ok(Some(a))
}

/// An error as one line for a user: the message inside Zenoh's Rust debug text, without
/// `Json5Err(Message {...})`, `location: Some(...)` or the source file it came from.
fn one_line(e: &Error) -> String {
    let mut text = e
        .to_string()
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ");
    if let Some(i) = text.find("msg: \"") {
        let head = text[..i].replace("Json5Err(", "").replace("Message { ", "");
        let rest = &text[i + 6..];
        let msg = rest.split("\", location").next().unwrap_or(rest);
        text = format!("{head}{msg}");
    }
    // Drop " at /path/to/file.rs:NNN" source locations.
    while let Some(at) = text.find(" at /") {
        let Some(rs) = text[at..].find(".rs:") else {
            break;
        };
        let mut end = at + rs + 4;
        end += text[end..].chars().take_while(char::is_ascii_digit).count();
        text.replace_range(at..end, "");
    }
    let text = text.replace("Single(", "").replace(")]", "]");
    text.trim_end_matches(['!', '.', ' ']).to_string()
}

/// Open the session; in client mode wait for a router that is not up yet, saying so once.
/// `Ok(None)`: Ctrl-C while waiting.
async fn open(opts: &ClientOptions) -> Result<Option<Client>, Error> {
    let mut told = false;
    loop {
        match Client::open(opts.clone()).await {
            Ok(c) => {
                if told {
                    eprintln!("watch: connected to {}", opts.connect.join(", "));
                }
                return Ok(Some(c));
            }
            Err(Error::Zenoh { op: "open", .. }) if opts.mode == Some(SessionMode::Client) => {
                if !told {
                    eprintln!(
                        "watch: waiting for a router at {}; Ctrl-C to stop",
                        opts.connect.join(", ")
                    );
                    told = true;
                }
            }
            Err(e) => return Err(e),
        }
        tokio::select! {
            _ = tokio::time::sleep(Duration::from_millis(500)) => {}
            _ = tokio::signal::ctrl_c() => return Ok(None),
        }
    }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
pub async fn main() -> ExitCode {
    let args = match parse() {
        Ok(Some(a)) => a,
        Ok(None) => {
            println!("{USAGE}");
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            eprintln!("watch: error: {e}");
            return ExitCode::from(EXIT_USAGE);
        }
    };
    let client = match open(&args.opts).await {
        Ok(Some(c)) => c,
        Ok(None) => {
            eprintln!("watch: stopped while waiting for a router");
            return ExitCode::from(EXIT_INTERRUPTED);
        }
        Err(e) => {
            eprintln!("watch: error: {}", one_line(&e));
            return ExitCode::from(EXIT_USAGE);
        }
    };
    if let Some(query) = args.query {
        let out = match query {
            Query::Gateways => client
                .gateways()
                .await
                .map(|names| serde_json::json!(names)),
            Query::Health(name) => client
                .health(&name)
                .await
                .map(|h| h.map_or(serde_json::Value::Null, |h| Message::from(h).to_json())),
            Query::Latest(kind) => client
                .latest(kind, args.team.unwrap_or_default())
                .await
                .map(|m| m.map_or(serde_json::Value::Null, |m| m.to_json())),
            Query::History(kind) => client
                .history(kind, args.team.unwrap_or_default(), args.since)
                .await
                .map(|frames| frames.iter().map(|f| f.to_json()).collect()),
        };
        let _ = client.close().await;
        return match out {
            Ok(v) => {
                println!("{v}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("watch: error: {}", one_line(&e));
                ExitCode::FAILURE
            }
        };
    }
    let subscription = client
        .subscribe::<Message>()
        .topic(args.topic)
        .team(args.team)
        .history(args.history);
    let mut sub = match subscription.await {
        Ok(s) => s,
        Err(e) => {
            eprintln!("watch: error: {}", one_line(&e));
            return ExitCode::from(EXIT_USAGE);
        }
    };
    eprintln!("watch: subscribed");
    let stdout = std::io::stdout();
    let mut n = 0;
    let mut code = ExitCode::SUCCESS;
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
            _ = tokio::signal::ctrl_c() => {
                if args.count > 0 {
                    code = ExitCode::from(EXIT_INTERRUPTED); // short of what was asked for
                }
                break;
            }
        }
    }
    drop(sub);
    let _ = client.close().await;
    code
}
