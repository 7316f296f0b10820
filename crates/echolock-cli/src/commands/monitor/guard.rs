//! Who may talk to the monitor. Every request must name the monitor's own address in its
//! `Host` header (a page of another site that resolves its own name to 127.0.0.1 — DNS
//! rebinding — names that site and is refused); every write (`POST`) must come from the
//! monitor's own page (`Origin`, `Sec-Fetch-Site`), as JSON (which a form of another site
//! cannot send without asking first, and the monitor never answers such a question), and,
//! when the monitor listens beyond this machine, with its token.

use std::net::IpAddr;

/// The rules for one listening address.
#[derive(Clone, Debug)]
pub struct Guard {
    /// The address it listens on.
    pub ip: IpAddr,
    /// Its port.
    pub port: u16,
    /// Host names allowed besides IP literals (and `localhost` on loopback): `--allow-host`.
    pub names: Vec<String>,
    /// The token a `POST` must carry (`X-Echolock-Token`), if any.
    pub token: Option<String>,
}

/// A refused request: the HTTP status and why.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Refused {
    /// HTTP status code.
    pub status: u16,
    /// What was wrong, in words.
    pub reason: String,
}

fn refused(status: u16, reason: String) -> Refused {
    Refused { status, reason }
}

/// `host[:port]` of a `Host` header: the name (brackets of an IPv6 literal removed) and the
/// port (80 when not given).
fn split_host(host: &str) -> Option<(String, u16)> {
    let (name, port) = if let Some(rest) = host.strip_prefix('[') {
        let (name, after) = rest.split_once(']')?;
        match after {
            "" => (name, None),
            p => (name, Some(p.strip_prefix(':')?)),
        }
    } else {
        match host.rsplit_once(':') {
            Some((n, p)) => (n, Some(p)),
            None => (host, None),
        }
    };
    let port = match port {
        Some(p) => p.parse().ok()?,
        None => 80,
    };
    Some((name.to_ascii_lowercase(), port))
}

/// Equal, in a time that does not depend on where the first difference is.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

impl Guard {
    /// The `Host` a request must name: this monitor's address, as an IP literal, or
    /// `localhost` when it listens on loopback, or a name given with `--allow-host`; with
    /// the monitor's port.
    pub fn check_host(&self, host: Option<&str>) -> Result<(), Refused> {
        let Some(host) = host else {
            return Err(refused(400, "the request has no Host header".into()));
        };
        let ok = split_host(host).is_some_and(|(name, port)| {
            port == self.port
                && match name.parse::<IpAddr>() {
                    // An IP literal cannot be rebound: this address, or any when the
                    // monitor listens on every address.
                    Ok(ip) => {
                        ip == self.ip
                            || self.ip.is_unspecified()
                            || (self.ip.is_loopback() && ip.is_loopback())
                    }
                    Err(_) => {
                        (name == "localhost" && (self.ip.is_loopback() || self.ip.is_unspecified()))
                            || self.names.iter().any(|n| n.eq_ignore_ascii_case(&name))
                    }
                }
        });
        if ok {
            Ok(())
        } else {
            Err(refused(
                403,
                format!(
                    "Host `{}` is not this monitor's address ({}:{}); \
                     open the monitor by its address, or allow a name with --allow-host",
                    crate::format::truncated(host),
                    self.ip,
                    self.port
                ),
            ))
        }
    }

    /// A write must come from the monitor's own page: `Origin` (when the browser sends one)
    /// is `http://` + the request's `Host`, `Sec-Fetch-Site` (when sent) is `same-origin`
    /// or `none`, the body is JSON, and the token is the monitor's (when it has one).
    pub fn check_write(
        &self,
        host: &str,
        origin: Option<&str>,
        fetch_site: Option<&str>,
        content_type: Option<&str>,
        token: Option<&str>,
    ) -> Result<(), Refused> {
        if let Some(o) = origin
            && !o.eq_ignore_ascii_case(&format!("http://{host}"))
        {
            return Err(refused(
                403,
                format!(
                    "a write from another origin (`{}`) is refused: only this monitor's page (http://{host}) may change anything",
                    crate::format::truncated(o)
                ),
            ));
        }
        if let Some(s) = fetch_site
            && !matches!(s, "same-origin" | "none")
        {
            return Err(refused(
                403,
                format!(
                    "a write from a {} page is refused: only this monitor's page may change anything",
                    crate::format::truncated(s)
                ),
            ));
        }
        let json = content_type.is_some_and(|c| {
            c.split(';')
                .next()
                .is_some_and(|m| m.trim().eq_ignore_ascii_case("application/json"))
        });
        if !json {
            return Err(refused(
                415,
                format!(
                    "Content-Type `{}`: a write must be JSON (application/json)",
                    crate::format::truncated(content_type.unwrap_or(""))
                ),
            ));
        }
        if let Some(want) = &self.token {
            match token {
                Some(t) if same(t.as_bytes(), want.as_bytes()) => {}
                Some(_) => {
                    return Err(refused(
                        401,
                        "X-Echolock-Token: wrong token; open the URL the monitor printed (it carries the token)".into(),
                    ));
                }
                None => {
                    return Err(refused(
                        401,
                        "a write needs the monitor's token (X-Echolock-Token); open the URL the monitor printed (it carries the token)".into(),
                    ));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn guard(ip: &str) -> Guard {
        Guard {
            ip: ip.parse().unwrap(),
            port: 8470,
            names: vec!["lab-pc.example".into()],
            token: None,
        }
    }

    #[test]
    fn hosts() {
        let g = guard("127.0.0.1");
        for ok in [
            "127.0.0.1:8470",
            "localhost:8470",
            "LOCALHOST:8470",
            "127.0.0.2:8470",
            "[::1]:8470",
            "lab-pc.example:8470",
        ] {
            assert_eq!(g.check_host(Some(ok)), Ok(()), "{ok}");
        }
        for bad in [
            "evil.example:8470",
            "127.0.0.1:8471",
            "127.0.0.1",
            "192.168.1.2:8470",
            "localhost",
            "",
            "[::1",
            "a:b:c",
        ] {
            assert_eq!(g.check_host(Some(bad)).unwrap_err().status, 403, "{bad}");
        }
        assert_eq!(g.check_host(None).unwrap_err().status, 400);
        let any = guard("0.0.0.0");
        assert_eq!(any.check_host(Some("192.168.1.2:8470")), Ok(()));
        assert!(any.check_host(Some("evil.example:8470")).is_err());
        let lan = guard("192.168.1.2");
        assert!(lan.check_host(Some("localhost:8470")).is_err());
        assert!(lan.check_host(Some("127.0.0.1:8470")).is_err());
        assert_eq!(lan.check_host(Some("192.168.1.2:8470")), Ok(()));
    }

    #[test]
    fn writes() {
        let mut g = guard("127.0.0.1");
        let h = "127.0.0.1:8470";
        let json = Some("application/json");
        assert_eq!(
            g.check_write(
                h,
                Some("http://127.0.0.1:8470"),
                Some("same-origin"),
                json,
                None
            ),
            Ok(())
        );
        assert_eq!(
            g.check_write(h, None, None, Some("application/json; charset=utf-8"), None),
            Ok(())
        );
        let other = g
            .check_write(h, Some("http://evil.example"), None, json, None)
            .unwrap_err();
        assert_eq!(other.status, 403);
        assert!(other.reason.contains("evil.example"));
        assert_eq!(
            g.check_write(h, Some("null"), None, json, None)
                .unwrap_err()
                .status,
            403
        );
        assert_eq!(
            g.check_write(h, None, Some("cross-site"), json, None)
                .unwrap_err()
                .status,
            403
        );
        assert_eq!(
            g.check_write(h, None, None, Some("text/plain"), None)
                .unwrap_err()
                .status,
            415
        );
        g.token = Some("s3cret".into());
        assert_eq!(
            g.check_write(h, None, None, json, None).unwrap_err().status,
            401
        );
        assert_eq!(
            g.check_write(h, None, None, json, Some("s3cre"))
                .unwrap_err()
                .status,
            401
        );
        assert_eq!(g.check_write(h, None, None, json, Some("s3cret")), Ok(()));
    }
}
