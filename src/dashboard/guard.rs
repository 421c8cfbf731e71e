//! Who may use the dashboard, decided before any route runs: the token (required off loopback),
//! the CSRF guard of actions, the `Host` check that keeps a loopback dashboard from being read by
//! a web page through DNS rebinding, and the headers every response carries. Pure decisions,
//! tested without a server; `mod.rs` applies them as a middleware.

/// The cookie that carries the token once `/?token=…` was opened.
pub const TOKEN_COOKIE: &str = "physsplat_token";
/// The header every POST carries with the page's CSRF token.
pub const CSRF_HEADER: &str = "x-physsplat-csrf";

/// What a request carries that the guard looks at.
#[derive(Debug, Default, Clone)]
pub struct RequestFacts<'a> {
    pub method_is_post: bool,
    pub host: Option<&'a str>,
    pub origin: Option<&'a str>,
    pub authorization: Option<&'a str>,
    pub cookie: Option<&'a str>,
    pub csrf: Option<&'a str>,
    /// `token` of the query string.
    pub query_token: Option<&'a str>,
}

/// The guard's settings.
#[derive(Debug, Clone)]
pub struct Policy {
    /// Required on every request when set.
    pub token: Option<String>,
    pub csrf: String,
    /// Host names a request may name: only checked when there is no token (loopback).
    pub hosts: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verdict {
    Allow,
    /// The token came in the query: set the cookie and send the browser on without it.
    SetCookieAndRedirect,
    Unauthorised,
    Forbidden(&'static str),
}

impl Policy {
    pub fn judge(&self, r: &RequestFacts) -> Verdict {
        match &self.token {
            Some(token) => {
                let bearer = r.authorization.and_then(|a| a.strip_prefix("Bearer ")).map(str::trim);
                let cookie = r.cookie.and_then(|c| cookie_value(c, TOKEN_COOKIE));
                if r.query_token.is_some_and(|t| same(t, token)) && !r.method_is_post {
                    return Verdict::SetCookieAndRedirect;
                }
                if !bearer.or(cookie).is_some_and(|t| same(t, token)) {
                    return Verdict::Unauthorised;
                }
            }
            None => {
                let host = r.host.map(host_name);
                if !host.is_some_and(|h| self.hosts.iter().any(|a| a.eq_ignore_ascii_case(h))) {
                    return Verdict::Forbidden(
                        "the Host header names no address of this dashboard; open it as \
                         http://127.0.0.1:PORT/ or http://localhost:PORT/",
                    );
                }
            }
        }
        if r.method_is_post {
            if !r.csrf.is_some_and(|t| same(t, &self.csrf)) {
                return Verdict::Forbidden(
                    "actions need the X-Physsplat-Csrf header of the dashboard's page",
                );
            }
            if let (Some(origin), Some(host)) = (r.origin, r.host) {
                let origin_host = origin.split_once("://").map_or(origin, |(_, h)| h);
                if !origin_host.eq_ignore_ascii_case(host) {
                    return Verdict::Forbidden("a request from another site's page is refused");
                }
            }
        }
        Verdict::Allow
    }
}

/// `host` of a `Host` header `host:port` (IPv6 in brackets kept as it is).
fn host_name(host: &str) -> &str {
    if host.starts_with('[') {
        return host.split_once(']').map_or(host, |(h, _)| &host[..h.len() + 1]);
    }
    host.rsplit_once(':').map_or(host, |(h, _)| h)
}

/// The value of cookie `name` in a `Cookie` header.
pub fn cookie_value<'a>(header: &'a str, name: &str) -> Option<&'a str> {
    header.split(';').find_map(|kv| {
        let (k, v) = kv.trim().split_once('=')?;
        (k == name).then_some(v)
    })
}

/// Compares secrets in time that does not depend on where they differ.
pub fn same(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// A random token of 32 hex characters from the kernel's random source.
pub fn random_token() -> std::io::Result<String> {
    use std::io::Read;
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut bytes)?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// Headers on every response: no framing, no sniffing, no referrer, and scripts, styles and
/// media only from the dashboard itself.
pub const SECURITY_HEADERS: &[(&str, &str)] = &[
    (
        "content-security-policy",
        "default-src 'self'; img-src 'self' data:; media-src 'self'; style-src 'self'; \
         frame-ancestors 'none'; form-action 'self'; base-uri 'none'",
    ),
    ("x-content-type-options", "nosniff"),
    ("x-frame-options", "DENY"),
    ("referrer-policy", "no-referrer"),
    ("cache-control", "no-store"),
];

#[cfg(test)]
mod tests {
    use super::*;

    fn loopback() -> Policy {
        Policy {
            token: None,
            csrf: "c".repeat(32),
            hosts: vec!["127.0.0.1".into(), "localhost".into(), "[::1]".into()],
        }
    }

    #[test]
    fn loopback_needs_a_known_host_and_actions_need_the_csrf_header() {
        let p = loopback();
        let get = RequestFacts { host: Some("127.0.0.1:8750"), ..Default::default() };
        assert_eq!(p.judge(&get), Verdict::Allow);
        let rebound = RequestFacts { host: Some("evil.example:8750"), ..Default::default() };
        assert!(matches!(p.judge(&rebound), Verdict::Forbidden(_)));
        assert!(matches!(p.judge(&RequestFacts::default()), Verdict::Forbidden(_)));
        let v6 = RequestFacts { host: Some("[::1]:8750"), ..Default::default() };
        assert_eq!(p.judge(&v6), Verdict::Allow);
        let csrf = "c".repeat(32);
        let post = RequestFacts { method_is_post: true, csrf: Some(&csrf), ..get.clone() };
        assert_eq!(p.judge(&post), Verdict::Allow);
        let no_csrf = RequestFacts { csrf: None, ..post.clone() };
        assert!(matches!(p.judge(&no_csrf), Verdict::Forbidden(_)));
        let wrong = RequestFacts { csrf: Some("d"), ..post.clone() };
        assert!(matches!(p.judge(&wrong), Verdict::Forbidden(_)));
        let cross = RequestFacts { origin: Some("http://evil.example"), ..post.clone() };
        assert!(matches!(p.judge(&cross), Verdict::Forbidden(_)));
        let same_site = RequestFacts { origin: Some("http://127.0.0.1:8750"), ..post };
        assert_eq!(p.judge(&same_site), Verdict::Allow);
    }

    #[test]
    fn with_a_token_every_request_needs_it_by_header_or_cookie() {
        let p = Policy { token: Some("s3cret".into()), ..loopback() };
        let bare = RequestFacts { host: Some("10.0.0.5:8750"), ..Default::default() };
        assert_eq!(p.judge(&bare), Verdict::Unauthorised);
        let bearer = RequestFacts { authorization: Some("Bearer s3cret"), ..bare.clone() };
        assert_eq!(p.judge(&bearer), Verdict::Allow, "any host once the token is right");
        let cookie = RequestFacts { cookie: Some("a=b; physsplat_token=s3cret"), ..bare.clone() };
        assert_eq!(p.judge(&cookie), Verdict::Allow);
        let wrong = RequestFacts { authorization: Some("Bearer s3cres"), ..bare.clone() };
        assert_eq!(p.judge(&wrong), Verdict::Unauthorised);
        let query = RequestFacts { query_token: Some("s3cret"), ..bare.clone() };
        assert_eq!(p.judge(&query), Verdict::SetCookieAndRedirect);
        let bad_query = RequestFacts { query_token: Some("nope"), ..bare };
        assert_eq!(p.judge(&bad_query), Verdict::Unauthorised);
        assert!(!same("ab", "abc") && same("", "") && !same("ab", "ac"));
        assert_eq!(random_token().unwrap().len(), 32);
    }
}
