//! How a machine's zenoh sessions encrypt and authenticate: the `--security` file, TOML, read
//! once per process and turned into zenoh's settings here and nowhere else.
//!
//! Without a security file zenoh's TCP transport is neither encrypted nor authenticated: anyone who
//! reaches the router's port can join the run, read its weights and send it rollouts. With `[tls]`
//! (and a `quic/` endpoint) every link is QUIC, encrypted with TLS 1.3, and with `mutual` the router admits only hosts whose
//! certificate its authority signed; with `[auth]` every session also proves a user's password
//! (zenoh's user-password authentication, on any transport).
//!
//! ```toml
//! [tls]
//! ca_certificate = "ca.pem"      # paths are relative to this file
//! certificate = "host.pem"
//! private_key = "host.key"
//! mutual = true
//!
//! [auth]
//! user = "quadtrack"
//! password_file = "password"     # its first line
//! users_file = "users"           # learner's machine only: `user:password` lines
//! ```

use std::fmt;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use sim::{ConfigError, ConfigFileError, TomlConfig};

/// The security file as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SecurityFile {
    /// Certificates for QUIC's TLS on every link; the endpoint must then be `quic/HOST:PORT`.
    pub tls: Option<TlsFile>,
    /// zenoh's user-password authentication of every session.
    pub auth: Option<AuthFile>,
}

/// The `[tls]` table.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsFile {
    /// PEM certificate of the authority that signed the router's certificate (and, with `mutual`,
    /// every host's).
    pub ca_certificate: PathBuf,
    /// PEM certificate of this machine, signed by that authority. The router's must name the
    /// address the run listens on, and 127.0.0.1 when that is 0.0.0.0 (the learner process
    /// connects to its own machine's router there).
    pub certificate: PathBuf,
    /// PEM private key of `certificate`.
    pub private_key: PathBuf,
    /// Whether the router also requires a certificate from every host (mutual TLS); without it,
    /// any machine that trusts the authority can join.
    #[serde(default = "mutual_by_default")]
    pub mutual: bool,
}

fn mutual_by_default() -> bool {
    true
}

/// The `[auth]` table.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AuthFile {
    /// The user this machine's sessions present.
    pub user: String,
    /// A file whose first line is that user's password (kept apart, so that the security file
    /// itself holds no secret).
    pub password_file: PathBuf,
    /// On the learner's machine: a file of `user:password` lines, the users its router admits
    /// (the learner's machine's own user among them). Required there, ignored elsewhere.
    pub users_file: Option<PathBuf>,
}

impl TomlConfig for SecurityFile {
    fn validate(&self) -> Result<(), ConfigError> {
        let refuse = |field, constraint, value: &dyn fmt::Debug| {
            Err(ConfigError::Constraint { field, constraint, value: format!("{value:?}") })
        };
        if let Some(auth) = &self.auth
            && (auth.user.is_empty() || auth.user.contains([':', '\n']))
        {
            return refuse("auth.user", "must be a name without `:` or line breaks", &auth.user);
        }
        Ok(())
    }
}

/// Why a security file was refused: one line, naming the file and the field.
#[derive(Debug, thiserror::Error)]
pub enum SecurityError {
    /// The file does not read or parse, or breaks a constraint.
    #[error("security file: {0}")]
    File(#[from] ConfigFileError),
    /// A file it names cannot be read.
    #[error("security file {file}: `{field}`: cannot read {path}: {error}")]
    Unreadable {
        /// The security file.
        file: PathBuf,
        /// The field that names the file.
        field: &'static str,
        /// The file named, as resolved.
        path: PathBuf,
        /// What the OS said.
        error: std::io::Error,
    },
    /// A file it names holds nothing usable.
    #[error("security file {file}: `{field}`: {path} {problem}")]
    Invalid {
        /// The security file.
        file: PathBuf,
        /// The field that names the file.
        field: &'static str,
        /// The file named, as resolved.
        path: PathBuf,
        /// What is wrong with it.
        problem: &'static str,
    },
    /// The router is to listen with `[auth]` but the file names no users for it.
    #[error(
        "security file {file}: `auth.users_file` is required on the learner's machine (the users its router admits)"
    )]
    NoUsers {
        /// The security file.
        file: PathBuf,
    },
}

/// A security file that was read and checked: every path resolved and readable, the password
/// read. Its `Debug` shows no password.
#[derive(Clone, PartialEq, Eq)]
pub struct Security {
    file: PathBuf,
    tls: Option<Tls>,
    auth: Option<Auth>,
}

#[derive(Debug, Clone, PartialEq, Eq)]
struct Tls {
    ca_certificate: PathBuf,
    certificate: PathBuf,
    private_key: PathBuf,
    mutual: bool,
}

#[derive(Clone, PartialEq, Eq)]
struct Auth {
    user: String,
    password: String,
    users_file: Option<PathBuf>,
}

impl fmt::Debug for Security {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Security")
            .field("file", &self.file)
            .field("tls", &self.tls)
            .field("auth_user", &self.auth.as_ref().map(|a| &a.user))
            .finish()
    }
}

impl Security {
    /// Reads and checks the security file at `path`.
    pub fn load(path: &Path) -> Result<Security, SecurityError> {
        let written = SecurityFile::read(path)?;
        let file = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
        let dir = file.parent().unwrap_or(Path::new("/")).to_path_buf();
        let readable = |field: &'static str, named: &Path| -> Result<(PathBuf, String), SecurityError> {
            let path = dir.join(named);
            let text = std::fs::read_to_string(&path).map_err(|error| SecurityError::Unreadable {
                file: file.clone(),
                field,
                path: path.clone(),
                error,
            })?;
            Ok((path, text))
        };
        let pem = |field: &'static str, named: &Path| -> Result<PathBuf, SecurityError> {
            let (path, text) = readable(field, named)?;
            if !text.contains("-----BEGIN ") {
                return Err(SecurityError::Invalid { file: file.clone(), field, path, problem: "is not PEM" });
            }
            Ok(path)
        };
        let tls = match &written.tls {
            None => None,
            Some(tls) => Some(Tls {
                ca_certificate: pem("tls.ca_certificate", &tls.ca_certificate)?,
                certificate: pem("tls.certificate", &tls.certificate)?,
                private_key: pem("tls.private_key", &tls.private_key)?,
                mutual: tls.mutual,
            }),
        };
        let auth = match &written.auth {
            None => None,
            Some(auth) => {
                let (path, text) = readable("auth.password_file", &auth.password_file)?;
                let password = text.lines().next().unwrap_or("").trim_end_matches('\r').to_string();
                if password.is_empty() {
                    let problem = "has no password on its first line";
                    return Err(SecurityError::Invalid { file, field: "auth.password_file", path, problem });
                }
                let users_file = match &auth.users_file {
                    None => None,
                    Some(named) => {
                        let (path, text) = readable("auth.users_file", named)?;
                        if !text
                            .lines()
                            .any(|line| line.split_once(':').is_some_and(|(u, p)| !u.is_empty() && !p.is_empty()))
                        {
                            let problem = "has no `user:password` line";
                            return Err(SecurityError::Invalid { file, field: "auth.users_file", path, problem });
                        }
                        Some(path)
                    }
                };
                Some(Auth { user: auth.user.clone(), password, users_file })
            }
        };
        Ok(Security { file, tls, auth })
    }

    /// The file this was read from (absolute), to hand to the processes this one starts.
    pub fn file(&self) -> &Path {
        &self.file
    }

    /// Whether links are encrypted (QUIC, with these certificates).
    pub fn has_tls(&self) -> bool {
        self.tls.is_some()
    }

    /// zenoh's settings (key, JSON5 value) for a session that connects and, if `listens`,
    /// also listens (the router, the learner).
    pub(crate) fn zenoh_settings(&self, listens: bool) -> Result<Vec<(&'static str, String)>, SecurityError> {
        let text = |path: &Path| format!("{:?}", path.to_string_lossy());
        let mut settings = Vec::new();
        if let Some(tls) = &self.tls {
            settings.push(("transport/link/tls/root_ca_certificate", text(&tls.ca_certificate)));
            settings.push(("transport/link/tls/enable_mtls", tls.mutual.to_string()));
            if listens {
                settings.push(("transport/link/tls/listen_certificate", text(&tls.certificate)));
                settings.push(("transport/link/tls/listen_private_key", text(&tls.private_key)));
            }
            // A connecting side presents its certificate only under mutual TLS, where the
            // listening side asks for it.
            if tls.mutual {
                settings.push(("transport/link/tls/connect_certificate", text(&tls.certificate)));
                settings.push(("transport/link/tls/connect_private_key", text(&tls.private_key)));
            }
        }
        if let Some(auth) = &self.auth {
            settings.push(("transport/auth/usrpwd/user", format!("{:?}", auth.user)));
            settings.push(("transport/auth/usrpwd/password", format!("{:?}", auth.password)));
            if listens {
                let users =
                    auth.users_file.as_ref().ok_or_else(|| SecurityError::NoUsers { file: self.file.clone() })?;
                settings.push(("transport/auth/usrpwd/dictionary_file", text(users)));
            }
        }
        Ok(settings)
    }
}
