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

impl ZenohOptions {
    /// The Zenoh configuration: the file, then the flags.
    pub fn config(&self) -> Result<zenoh::Config, TransportError> {
        let mut config = match &self.config_file {
            Some(p) => zenoh::Config::from_file(p)
                .map_err(|e| TransportError::Config(format!("--zenoh-config {}: {e}", p.display())))?,
            None => zenoh::Config::default(),
        };
        for e in self.listen.iter().chain(&self.connect) {
            if e.split_once('/')
                .is_none_or(|(proto, addr)| proto.is_empty() || addr.is_empty())
            {
                return Err(TransportError::Config(format!(
                    "endpoint {e:?}: expected PROTOCOL/ADDRESS:PORT, e.g. tcp/127.0.0.1:7447"
                )));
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
            .map_err(|e| TransportError::Open(e.to_string()))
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
