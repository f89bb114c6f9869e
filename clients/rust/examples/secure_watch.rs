//! `watch`, built with the `tls` and `usrpwd` features for the secure profile in `deploy/`:
//!
//!     cargo run --example secure_watch --features tls,usrpwd -- \
//!         --zenoh-config laptop-pit1.json5 --latest status --team 1234

#[path = "watch.rs"]
mod watch;

fn main() -> std::process::ExitCode {
    watch::main()
}
