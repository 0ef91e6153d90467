//! The aquadepth client: a typed [`Client`] for `/enhance`, `/depth`, `/evaluate` and
//! `/stream` over reqwest + tokio, for surface-station programs and `aquadepth client`.
//!
//! It speaks the server's own types: the query structs of [`crate::http`] (serialised as the
//! query string), [`DepthHeaders`] for the response headers and [`Problem`] for error bodies,
//! so the two sides cannot drift apart. Retries and their limits are in [`retry`]; files
//! (inputs, mirrored output names, atomic writes) in [`files`]; the live stream in [`stream`].

pub mod files;
pub mod retry;
pub mod stream;

use std::sync::Arc;
use std::time::Duration;

use bytes::Bytes;
use reqwest::StatusCode;
use reqwest::header::{HeaderMap, RETRY_AFTER};

use crate::http::depth::DepthQuery;
use crate::http::enhance::EnhanceQuery;
use crate::http::evaluate::EvaluateQuery;
use crate::http::headers::{self, DepthHeaders};
use crate::http::problem::{PROBLEM_JSON, Problem};
use retry::{Limiter, RetryPolicy, Stats, parse_retry_after};

/// How to reach the server.
#[derive(Debug, Clone)]
pub struct ClientConfig {
    /// `http://host:port` (a trailing `/` is ignored).
    pub base_url: String,
    /// Bearer token for servers started with `--api-keys-file`.
    pub token: Option<String>,
    /// Limit for one whole request (upload, queue, work, download).
    pub timeout: Duration,
    pub connect_timeout: Duration,
    /// Most requests in flight at once through this client.
    pub concurrency: usize,
    pub retry: RetryPolicy,
}

impl ClientConfig {
    pub fn new(base_url: impl Into<String>) -> ClientConfig {
        ClientConfig {
            base_url: base_url.into(),
            token: None,
            timeout: Duration::from_secs(120),
            connect_timeout: Duration::from_secs(5),
            concurrency: 4,
            retry: RetryPolicy::default(),
        }
    }
}

/// Why a call failed.
#[derive(Debug, Clone, thiserror::Error)]
pub enum ClientError {
    /// The server answered with an error status; `problem` is its problem+json body.
    #[error("{}{}", status_text(*.status, .problem.as_deref(), .body), gave_up(*.retries, .note))]
    Status {
        status: u16,
        problem: Option<Box<Problem>>,
        /// The start of a body that was not a problem document.
        body: String,
        /// Retries made before giving up.
        retries: u32,
        /// Why no further retry was made, when one could have been.
        note: Option<String>,
    },
    /// No answer: connection refused or reset, or the request timed out.
    #[error("cannot reach {url}: {detail}{}", gave_up(*.retries, &None))]
    Connect {
        url: String,
        detail: String,
        retries: u32,
    },
    /// An answer that is not what the protocol says.
    #[error("unexpected response from {url}: {detail}")]
    Protocol { url: String, detail: String },
    /// The client was set up wrongly (base URL, token).
    #[error("{0}")]
    Config(String),
}

fn status_text(status: u16, problem: Option<&Problem>, body: &str) -> String {
    let reason = StatusCode::from_u16(status)
        .ok()
        .and_then(|s| s.canonical_reason())
        .unwrap_or("");
    match problem {
        Some(p) => format!("{status} {reason}: {}", p.detail),
        None if body.is_empty() => format!("{status} {reason}"),
        None => format!("{status} {reason}: {body}"),
    }
}

fn gave_up(retries: u32, note: &Option<String>) -> String {
    match (retries, note) {
        (0, None) => String::new(),
        (n, None) => format!(" (after {n} retries)"),
        (n, Some(why)) => format!(" (after {n} retries; {why})"),
    }
}

impl ClientError {
    /// The HTTP status, when the server answered.
    pub fn status(&self) -> Option<u16> {
        match self {
            ClientError::Status { status, .. } => Some(*status),
            _ => None,
        }
    }

    /// The server's problem `detail`, when it sent one.
    pub fn detail(&self) -> Option<&str> {
        match self {
            ClientError::Status {
                problem: Some(p), ..
            } => Some(&p.detail),
            _ => None,
        }
    }

    /// An error that every other request of the run would get too, so a batch stops at
    /// once: a refused key (401, 403), a request the server rejects whatever the frame (400
    /// bad parameter, 404 unknown model or endpoint, 405), a server that cannot be reached
    /// even after retries, a misconfigured client.
    pub fn stops_the_run(&self) -> bool {
        match self {
            ClientError::Status { status, .. } => matches!(status, 400 | 401 | 403 | 404 | 405),
            ClientError::Connect { .. } | ClientError::Config(_) => true,
            ClientError::Protocol { .. } => false,
        }
    }
}

impl Enhanced {
    fn from_answer(a: Answer) -> Enhanced {
        Enhanced {
            content_type: header_text(&a.headers, "content-type").unwrap_or_default(),
            method: header_text(&a.headers, headers::X_ENHANCE_METHOD).unwrap_or_default(),
            timings: timings_of(&a.headers),
            bytes: a.body,
        }
    }
}

/// The range part of a `seathru` request ([`Client::restore`]).
#[derive(Debug, Clone)]
pub enum RangePart {
    /// A metric depth map file.
    Depth(Bytes),
    /// A range points file (CSV or JSON).
    Points(Bytes),
}

/// An `/enhance` answer.
#[derive(Debug, Clone)]
pub struct Enhanced {
    pub bytes: Bytes,
    pub content_type: String,
    /// `X-Enhance-Method`.
    pub method: String,
    /// `Server-Timing`, as (stage, ms).
    pub timings: Vec<(String, f64)>,
}

/// A `/depth` answer.
#[derive(Debug, Clone)]
pub struct Depth {
    pub bytes: Bytes,
    pub content_type: String,
    pub headers: DepthHeaders,
    pub timings: Vec<(String, f64)>,
}

/// What `/evaluate` scores: a camera image the server predicts from, or a prediction.
#[derive(Debug, Clone)]
pub enum EvaluateInput {
    Image(Bytes),
    Prediction(Bytes),
}

/// The parts of one `/evaluate` request.
#[derive(Debug, Clone)]
pub struct EvaluateRequest {
    pub input: EvaluateInput,
    pub ground_truth: Bytes,
    /// The ground truth's validity mask (`mask`).
    pub mask: Option<Bytes>,
    /// The guide of `refine=mask` (`refine_mask`).
    pub refine_mask: Option<Bytes>,
}

/// A client for one server. Cheap to clone; clones share the connection pool, the retry
/// budget, the adaptive concurrency limit and the counters.
#[derive(Debug, Clone)]
pub struct Client {
    http: reqwest::Client,
    base: Arc<str>,
    token: Option<Arc<str>>,
    retry: Arc<RetryPolicy>,
    limiter: Arc<Limiter>,
    stats: Arc<Stats>,
}

/// The reqwest error and its causes, in one line ("error sending request: … : Connection
/// refused").
fn chain(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut src = e.source();
    while let Some(s) = src {
        let t = s.to_string();
        if !out.contains(&t) {
            out.push_str(": ");
            out.push_str(&t);
        }
        src = s.source();
    }
    out
}

/// A successful answer's headers and body.
struct Answer {
    headers: HeaderMap,
    body: Bytes,
}

fn header_text(h: &HeaderMap, name: &str) -> Option<String> {
    h.get(name)?.to_str().ok().map(str::to_owned)
}

/// The error of a non-success answer, its problem+json body parsed.
pub(crate) fn status_error(status: u16, headers: &HeaderMap, body: &[u8]) -> ClientError {
    let is_problem = headers
        .get(reqwest::header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|t| t.starts_with(PROBLEM_JSON));
    let problem = is_problem
        .then(|| serde_json::from_slice::<Problem>(body).ok())
        .flatten()
        .map(Box::new);
    let body = if problem.is_some() {
        String::new()
    } else {
        String::from_utf8_lossy(&body[..body.len().min(200)])
            .trim()
            .to_owned()
    };
    ClientError::Status {
        status,
        problem,
        body,
        retries: 0,
        note: None,
    }
}

impl Client {
    pub fn new(cfg: ClientConfig) -> Result<Client, ClientError> {
        let base = cfg.base_url.trim_end_matches('/').to_owned();
        let url = reqwest::Url::parse(&base)
            .map_err(|e| ClientError::Config(format!("--server {base:?} is not a URL: {e}")))?;
        if url.scheme() != "http" {
            return Err(ClientError::Config(format!(
                "--server {base:?}: only http:// is supported (this build has no TLS)"
            )));
        }
        if let Some(t) = &cfg.token
            && (t.is_empty() || t.bytes().any(|b| !b.is_ascii_graphic()))
        {
            return Err(ClientError::Config(
                "the API key is empty or contains whitespace or a non-printable character".into(),
            ));
        }
        let http = reqwest::Client::builder()
            // A station talks to a service on its own network: proxies from the environment
            // would only get in the way.
            .no_proxy()
            .timeout(cfg.timeout)
            .connect_timeout(cfg.connect_timeout)
            .pool_max_idle_per_host(cfg.concurrency.max(1))
            .tcp_nodelay(true)
            .build()
            .map_err(|e| ClientError::Config(chain(&e)))?;
        Ok(Client {
            http,
            base: base.into(),
            token: cfg.token.map(Into::into),
            retry: Arc::new(cfg.retry),
            limiter: Arc::new(Limiter::new(cfg.concurrency)),
            stats: Arc::new(Stats::default()),
        })
    }

    /// The base URL, without a trailing `/`.
    pub fn base_url(&self) -> &str {
        &self.base
    }

    pub(crate) fn token(&self) -> Option<&str> {
        self.token.as_deref()
    }

    /// Requests and retries so far.
    pub fn stats(&self) -> &Stats {
        &self.stats
    }

    /// The adaptive concurrency limit's current value.
    pub fn concurrency_limit(&self) -> usize {
        self.limiter.limit()
    }

    /// The retry settings.
    pub fn retry_policy(&self) -> &RetryPolicy {
        &self.retry
    }

    /// `POST /enhance` with the image as the raw body.
    pub async fn enhance(&self, image: Bytes, q: &EnhanceQuery) -> Result<Enhanced, ClientError> {
        let a = self
            .post("/enhance", &|rb| {
                rb.query(q)
                    .header(reqwest::header::CONTENT_TYPE, "application/octet-stream")
                    .body(image.clone())
            })
            .await?;
        Ok(Enhanced::from_answer(a))
    }

    /// `POST /enhance?method=seathru` with the frame's range as a multipart part beside the
    /// image (`depth`: a metric map; `points`: range points). With `range_min`/`range_max` in
    /// the query instead, [`Client::enhance`] sends it.
    pub async fn restore(
        &self,
        image: Bytes,
        range: &RangePart,
        q: &EnhanceQuery,
    ) -> Result<Enhanced, ClientError> {
        let a = self
            .post("/enhance", &|rb| {
                let (name, bytes) = match range {
                    RangePart::Depth(b) => ("depth", b),
                    RangePart::Points(b) => ("points", b),
                };
                let form = reqwest::multipart::Form::new()
                    .part(
                        "image",
                        reqwest::multipart::Part::stream(image.clone()).file_name("image"),
                    )
                    .part(
                        name,
                        reqwest::multipart::Part::stream(bytes.clone()).file_name(name),
                    );
                rb.query(q).multipart(form)
            })
            .await?;
        Ok(Enhanced::from_answer(a))
    }

    /// `POST /depth` with the image as the raw body.
    pub async fn depth(&self, image: Bytes, q: &DepthQuery) -> Result<Depth, ClientError> {
        self.depth_with_mask(image, None, q).await
    }

    /// `POST /depth`; with a mask (for `refine=mask`) image and mask go as multipart parts
    /// `image` and `mask`, without one the image is the raw body.
    pub async fn depth_with_mask(
        &self,
        image: Bytes,
        mask: Option<Bytes>,
        q: &DepthQuery,
    ) -> Result<Depth, ClientError> {
        let a = self
            .post("/depth", &|rb| match &mask {
                None => rb
                    .query(q)
                    .header(reqwest::header::CONTENT_TYPE, "application/octet-stream")
                    .body(image.clone()),
                Some(m) => {
                    let form = reqwest::multipart::Form::new()
                        .part(
                            "image",
                            reqwest::multipart::Part::stream(image.clone()).file_name("image"),
                        )
                        .part(
                            "mask",
                            reqwest::multipart::Part::stream(m.clone()).file_name("mask"),
                        );
                    rb.query(q).multipart(form)
                }
            })
            .await?;
        let headers = DepthHeaders::read(&a.headers).map_err(|detail| ClientError::Protocol {
            url: format!("{}/depth", self.base),
            detail,
        })?;
        Ok(Depth {
            content_type: header_text(&a.headers, "content-type").unwrap_or_default(),
            timings: timings_of(&a.headers),
            headers,
            bytes: a.body,
        })
    }

    /// `POST /evaluate` (multipart); the server's JSON answer.
    pub async fn evaluate(
        &self,
        req: &EvaluateRequest,
        q: &EvaluateQuery,
    ) -> Result<serde_json::Value, ClientError> {
        let a = self
            .post("/evaluate", &|rb| {
                let part = |b: &Bytes, name: &'static str| {
                    reqwest::multipart::Part::stream(b.clone()).file_name(name)
                };
                let mut form = reqwest::multipart::Form::new()
                    .part("ground_truth", part(&req.ground_truth, "ground_truth"));
                form = match &req.input {
                    EvaluateInput::Image(b) => form.part("image", part(b, "image")),
                    EvaluateInput::Prediction(b) => form.part("prediction", part(b, "prediction")),
                };
                if let Some(m) = &req.mask {
                    form = form.part("mask", part(m, "mask"));
                }
                if let Some(m) = &req.refine_mask {
                    form = form.part("refine_mask", part(m, "refine_mask"));
                }
                rb.query(q).multipart(form)
            })
            .await?;
        serde_json::from_slice(&a.body).map_err(|e| ClientError::Protocol {
            url: format!("{}/evaluate", self.base),
            detail: format!("the body is not JSON: {e}"),
        })
    }

    /// One POST with the retry policy: the request is rebuilt by `build` for every attempt.
    async fn post(
        &self,
        path: &str,
        build: &(dyn Fn(reqwest::RequestBuilder) -> reqwest::RequestBuilder + Sync),
    ) -> Result<Answer, ClientError> {
        let url = format!("{}{path}", self.base);
        let policy = &*self.retry;
        let (mut overloads, mut transients, mut retries) = (0u32, 0u32, 0u32);
        loop {
            let permit = self.limiter.acquire().await;
            let mut rb = self.http.post(&url);
            if let Some(t) = &self.token {
                rb = rb.bearer_auth(t);
            }
            self.stats.sent();
            // The body is read inside the attempt: a connection cut mid-answer is retried too.
            let outcome = match build(rb).send().await {
                Ok(res) => {
                    let status = res.status();
                    let headers = res.headers().clone();
                    res.bytes().await.map(|body| (status, headers, body))
                }
                Err(e) => Err(e),
            };
            let (delay, err) = match outcome {
                Ok((status, headers, body)) if status.is_success() => {
                    self.limiter.on_success();
                    return Ok(Answer { headers, body });
                }
                Ok((status, headers, body)) => {
                    let err = status_error(status.as_u16(), &headers, &body);
                    match status.as_u16() {
                        503 => {
                            self.limiter.on_overload(permit);
                            let ra = parse_retry_after(
                                headers.get(RETRY_AFTER).and_then(|v| v.to_str().ok()),
                            );
                            overloads += 1;
                            let delay = (overloads <= policy.max_overload_retries)
                                .then(|| policy.overload_delay(overloads, ra));
                            (delay, err)
                        }
                        504 => {
                            drop(permit);
                            transients += 1;
                            let delay = (transients <= policy.max_transient_retries)
                                .then(|| policy.backoff(transients));
                            (delay, err)
                        }
                        _ => return Err(with_retries(err, retries, None)),
                    }
                }
                Err(e) => {
                    drop(permit);
                    transients += 1;
                    let delay = (transients <= policy.max_transient_retries)
                        .then(|| policy.backoff(transients));
                    let detail = if e.is_timeout() {
                        format!("no answer within the time limit ({})", chain(&e))
                    } else {
                        chain(&e)
                    };
                    let err = ClientError::Connect {
                        url: url.clone(),
                        detail,
                        retries: 0,
                    };
                    (delay, err)
                }
            };
            match delay {
                Some(d) if self.stats.take_retry(policy.budget) => {
                    retries += 1;
                    tokio::time::sleep(d).await;
                }
                Some(_) => {
                    return Err(with_retries(
                        err,
                        retries,
                        Some("the run's retry budget is spent".into()),
                    ));
                }
                None => return Err(with_retries(err, retries, None)),
            }
        }
    }
}

fn with_retries(err: ClientError, n: u32, why: Option<String>) -> ClientError {
    match err {
        ClientError::Status {
            status,
            problem,
            body,
            ..
        } => ClientError::Status {
            status,
            problem,
            body,
            retries: n,
            note: why,
        },
        ClientError::Connect { url, detail, .. } => ClientError::Connect {
            url,
            detail,
            retries: n,
        },
        other => other,
    }
}

fn timings_of(h: &HeaderMap) -> Vec<(String, f64)> {
    h.get(headers::SERVER_TIMING)
        .and_then(|v| v.to_str().ok())
        .map(headers::parse_server_timing)
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_read_like_the_server_wrote_them() {
        let mut h = HeaderMap::new();
        h.insert("content-type", PROBLEM_JSON.parse().unwrap());
        let body = serde_json::to_vec(&Problem::new(
            axum::http::StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported-media",
            "truncated PNG",
        ))
        .unwrap();
        let e = status_error(415, &h, &body);
        assert_eq!(e.to_string(), "415 Unsupported Media Type: truncated PNG");
        assert_eq!(e.detail(), Some("truncated PNG"));
        assert!(!e.stops_the_run());
        let e = with_retries(status_error(401, &h, &body), 2, Some("why".into()));
        assert!(e.stops_the_run());
        assert!(e.to_string().ends_with("(after 2 retries; why)"), "{e}");
        let e = status_error(502, &HeaderMap::new(), b"bad gateway\n");
        assert_eq!(e.to_string(), "502 Bad Gateway: bad gateway");
    }

    #[test]
    fn queries_serialise_without_unset_options() {
        let q = DepthQuery {
            model: Some("prior".into()),
            gf_radius: Some(3),
            ..DepthQuery::default()
        };
        let s = serde_json::to_value(&q).unwrap();
        assert_eq!(s["model"], "prior");
        let url = reqwest::Url::parse_with_params("http://x/depth", &[("a", "b")]).unwrap();
        let req = reqwest::Client::new().post(url).query(&q).build().unwrap();
        assert_eq!(req.url().query(), Some("a=b&model=prior&gf_radius=3"));
    }

    #[test]
    fn only_plain_http_urls_are_accepted() {
        assert!(Client::new(ClientConfig::new("https://x:1")).is_err());
        assert!(Client::new(ClientConfig::new("not a url")).is_err());
        let c = Client::new(ClientConfig::new("http://127.0.0.1:9/")).unwrap();
        assert_eq!(c.base_url(), "http://127.0.0.1:9");
    }
}
