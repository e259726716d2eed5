//! The Zenoh session of a live process: peer mode, multicast scouting off, explicit
//! endpoints.
//!
//! A JSON5 configuration file (`--zenoh-config`) is read first; then the flags override
//! it: `mode` is `peer` unless the file says otherwise, multicast scouting is off (the
//! file cannot turn it on: tests and CI must stay on loopback), and `--zenoh-listen` /
//! `--zenoh-connect` replace the file's endpoints when given. Without a file, a process
//! listens only where `--zenoh-listen` says (none: it only connects), never on Zenoh's
//! default of every interface.

use std::path::PathBuf;

use zenoh::Wait;

/// How to open the session.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ZenohOptions {
    /// Endpoints to listen on (`tcp/127.0.0.1:7447`).
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// A Zenoh JSON5 configuration file read first.
    pub config_file: Option<PathBuf>,
}

/// The session could not be configured or opened.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The configuration file or an endpoint is not acceptable (exit code 2).
    #[error("{0}")]
    Config(String),
    /// Zenoh refused to open the session.
    #[error("cannot open the Zenoh session: {0}")]
    Open(String),
}

fn json_list(items: &[String]) -> String {
    serde_json::to_string(items).unwrap_or_else(|_| "[]".into())
}

/// Checks an endpoint of the command line before Zenoh sees it (Zenoh's own refusal comes
/// only when the session opens, and names a source file of the dependency): the protocol
/// is `tcp`, the only transport built in; the address is `HOST:PORT` with a port in
/// 0–65535 (`[v6]:PORT` for IPv6); Zenoh's `?metadata` and `#config` suffixes are let through.
fn check_endpoint(endpoint: &str) -> Result<(), String> {
    let (proto, rest) = endpoint.split_once('/').ok_or_else(|| "no protocol".to_string())?;
    if proto != "tcp" {
        return Err(format!("protocol {proto:?} is not built in (only tcp)"));
    }
    let address = rest.split(['?', '#']).next().unwrap_or_default();
    let (host, port) = address
        .rsplit_once(':')
        .ok_or_else(|| format!("address {address:?} has no port"))?;
    if host.is_empty() || host == "[]" {
        return Err(format!("address {address:?} has no host"));
    }
    if port.parse::<u16>().is_err() {
        return Err(format!("port {port:?} is not a number in 0–65535"));
    }
    Ok(())
}

/// A Zenoh error as one line without the source location Zenoh appends (` at
/// /…/src/lib.rs:62.`), which names a file of the dependency, not of the user's.
fn zenoh_message(error: &dyn std::fmt::Display) -> String {
    let text = error.to_string().replace(['\n', '\r'], " ");
    match text.rfind(" at /").or_else(|| text.rfind(" at ")) {
        Some(k) if text[k..].contains(".rs:") => text[..k].trim_end().to_string(),
        _ => text,
    }
}

impl ZenohOptions {
    /// The Zenoh configuration: the file, then the flags.
    pub fn config(&self) -> Result<zenoh::Config, TransportError> {
        let mut config = match &self.config_file {
            Some(p) => zenoh::Config::from_file(p)
                .map_err(|e| TransportError::Config(format!("--zenoh-config {}: {e}", p.display())))?,
            None => zenoh::Config::default(),
        };
        let flags = [("--zenoh-listen", &self.listen), ("--zenoh-connect", &self.connect)];
        for (flag, endpoints) in flags {
            for e in endpoints {
                check_endpoint(e).map_err(|why| {
                    TransportError::Config(format!(
                        "{flag} {e:?}: {why}; expected tcp/ADDRESS:PORT, e.g. tcp/127.0.0.1:7447"
                    ))
                })?;
            }
        }
        let mut set = |key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| TransportError::Config(format!("zenoh configuration {key} = {value}: {e}")))
        };
        if self.config_file.is_none() {
            set("mode", "\"peer\"".into())?;
        }
        set("scouting/multicast/enabled", "false".into())?;
        if !self.listen.is_empty() || self.config_file.is_none() {
            // Without a file, no listen flag means no listener: Zenoh's peer default would
            // listen on every interface (`tcp/[::]:0`).
            set("listen/endpoints", json_list(&self.listen))?;
        }
        if !self.connect.is_empty() {
            // A peer keeps trying an endpoint that is not up yet in the background (Zenoh's
            // peer default): the other process may start later.
            set("connect/endpoints", json_list(&self.connect))?;
        }
        Ok(config)
    }

    /// Opens the session.
    pub fn open(&self) -> Result<zenoh::Session, TransportError> {
        let config = self.config()?;
        zenoh::open(config)
            .wait()
            .map_err(|e| TransportError::Open(zenoh_message(&e)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_malformed_endpoint_is_refused_with_its_text() {
        let opts = ZenohOptions {
            listen: vec!["127.0.0.1:7447".into()],
            ..ZenohOptions::default()
        };
        let err = opts.config().map(|_| ()).unwrap_err().to_string();
        assert!(err.contains("127.0.0.1:7447") && err.contains("tcp/"), "{err}");
    }

    #[test]
    fn a_port_that_is_not_a_number_is_refused_naming_the_flag() {
        // Before: accepted here, then refused by zenoh::open with exit 1 and a path of
        // zenoh-link-commons.
        for (listen, connect, flag) in [
            (vec!["tcp/127.0.0.1:notaport".to_string()], vec![], "--zenoh-listen"),
            (vec![], vec!["tcp/127.0.0.1:70000".to_string()], "--zenoh-connect"),
            (vec![], vec!["udp/127.0.0.1:7447".to_string()], "--zenoh-connect"),
            (vec!["tcp/127.0.0.1".to_string()], vec![], "--zenoh-listen"),
        ] {
            let opts = ZenohOptions {
                listen: listen.clone(),
                connect: connect.clone(),
                config_file: None,
            };
            let err = opts.config().map(|_| ()).unwrap_err().to_string();
            let value = listen.iter().chain(&connect).next().unwrap();
            assert!(err.starts_with(flag) && err.contains(value.as_str()), "{err}");
        }
        for ok in [
            "tcp/127.0.0.1:0",
            "tcp/[::1]:7447",
            "tcp/localhost:7447?rel=1",
            "tcp/host:1#iface=lo",
        ] {
            assert_eq!(check_endpoint(ok), Ok(()), "{ok}");
        }
    }

    #[test]
    fn zenoh_errors_lose_the_source_location_of_the_dependency() {
        let raw = "invalid port value at /root/.cargo/registry/src/x/zenoh-link-commons-1.10.2/src/lib.rs:62.";
        assert_eq!(zenoh_message(&raw), "invalid port value");
        assert_eq!(zenoh_message(&"address in use"), "address in use");
    }

    #[test]
    fn flags_set_peer_mode_and_turn_multicast_off() {
        let opts = ZenohOptions {
            listen: vec!["tcp/127.0.0.1:0".into()],
            connect: vec!["tcp/127.0.0.1:9".into()],
            config_file: None,
        };
        let config = opts.config().unwrap();
        let connect = config.get_json("connect/endpoints").unwrap();
        assert!(connect.contains("tcp/127.0.0.1:9"), "{connect}");
        assert_eq!(config.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(config.get_json("mode").unwrap(), "\"peer\"");
    }

    #[test]
    fn connecting_only_listens_nowhere_not_on_every_interface() {
        let opts = ZenohOptions {
            connect: vec!["tcp/127.0.0.1:9".into()],
            ..ZenohOptions::default()
        };
        let listen = opts.config().unwrap().get_json("listen/endpoints").unwrap();
        assert!(
            !listen.contains("::") && !listen.contains("0.0.0.0") && !listen.contains("tcp/"),
            "{listen}"
        );
    }

    #[test]
    fn a_missing_config_file_is_named() {
        let opts = ZenohOptions {
            config_file: Some("/nonexistent/zenoh.json5".into()),
            ..ZenohOptions::default()
        };
        let err = opts.config().map(|_| ()).unwrap_err().to_string();
        assert!(err.contains("/nonexistent/zenoh.json5"), "{err}");
    }
}
