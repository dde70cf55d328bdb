//! The service's own extractors, so every rejection (wrong content type, body too
//! large, unreadable body, bad query) has the one JSON error shape.

use std::error::Error as StdError;
use std::time::Duration;

use std::sync::Arc;

use axum::body::{Body, Bytes};
use axum::http::{HeaderMap, StatusCode, header};
use bytes::BytesMut;
use http_body_util::BodyExt;
use http_body_util::LengthLimitError;
use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use super::error::ApiError;

/// The media type of a request (`type/subtype`, lower case, parameters dropped),
/// or `None` when the header is missing or not text.
pub fn media_type(headers: &HeaderMap) -> Option<String> {
    let value = headers.get(header::CONTENT_TYPE)?.to_str().ok()?;
    let essence = value.split(';').next().unwrap_or("").trim();
    (!essence.is_empty()).then(|| essence.to_ascii_lowercase())
}

/// The bytes of request bodies the server holds at once (read, waiting for a slot or
/// being worked on), as a semaphore of one permit per byte: a body that would take the
/// total past it is refused with 503 as it arrives, so queued requests cannot hold
/// unbounded memory.
#[derive(Clone, Debug)]
pub struct BodyBudget {
    bytes: Arc<Semaphore>,
    limit: usize,
}

impl BodyBudget {
    /// A budget of `limit` bytes.
    pub fn new(limit: usize) -> BodyBudget {
        let limit = limit.min(Semaphore::MAX_PERMITS);
        BodyBudget {
            bytes: Arc::new(Semaphore::new(limit)),
            limit,
        }
    }

    /// Bytes of bodies held now.
    pub fn held(&self) -> usize {
        self.limit - self.bytes.available_permits()
    }

    fn take(&self, n: usize, held: &mut Option<OwnedSemaphorePermit>) -> Result<(), ApiError> {
        let n =
            u32::try_from(n).map_err(|_| ApiError::too_large("request body chunk too large"))?;
        let permit = self.bytes.clone().try_acquire_many_owned(n).map_err(|_| {
            ApiError::unavailable(format!(
                "the server holds {} MiB of request bodies, its limit; retry shortly",
                self.limit >> 20
            ))
        })?;
        match held {
            Some(p) => p.merge(permit),
            None => *held = Some(permit),
        }
        Ok(())
    }
}

/// A body read whole, with the share of the [`BodyBudget`] it holds until dropped.
#[derive(Debug)]
pub struct HeldBody {
    /// The bytes.
    pub bytes: Bytes,
    _budget: Option<OwnedSemaphorePermit>,
}

/// Reads a whole body of at most `limit` bytes within `timeout`, charging it to
/// `budget` as it arrives: 413 above the limit, 408 when it does not arrive in time (a
/// client sending a byte now and then), 503 when the budget is spent, 400 when the
/// stream breaks.
pub async fn read_body(
    body: Body,
    limit: usize,
    timeout: Duration,
    budget: &BodyBudget,
) -> Result<HeldBody, ApiError> {
    let read = async {
        let mut body = http_body_util::Limited::new(body, limit);
        let mut bytes = BytesMut::new();
        let mut held = None;
        while let Some(frame) = body.frame().await {
            let frame = frame.map_err(|err| body_error(&*err, limit))?;
            if let Ok(data) = frame.into_data() {
                budget.take(data.len(), &mut held)?;
                bytes.extend_from_slice(&data);
            }
        }
        Ok(HeldBody {
            bytes: bytes.freeze(),
            _budget: held,
        })
    };
    tokio::time::timeout(timeout, read).await.map_err(|_| {
        ApiError::new(
            StatusCode::REQUEST_TIMEOUT,
            format!(
                "the request body did not arrive within the limit of {} ms",
                timeout.as_millis()
            ),
        )
    })?
}

fn body_error(err: &(dyn StdError + 'static), limit: usize) -> ApiError {
    if exceeds_limit(err) {
        ApiError::too_large(format!(
            "request body is larger than the limit of {limit} bytes"
        ))
    } else {
        ApiError::bad_request(format!("cannot read the request body: {err}"))
    }
}

/// Whether a body error, anywhere in its chain, is a length-limit error.
fn exceeds_limit(err: &(dyn StdError + 'static)) -> bool {
    let mut cur: Option<&(dyn StdError + 'static)> = Some(err);
    while let Some(e) = cur {
        if e.is::<LengthLimitError>() {
            return true;
        }
        cur = e.source();
    }
    false
}

/// Requires a JSON body (`application/json`, or any `+json` type): 415 otherwise.
pub fn require_json(headers: &HeaderMap) -> Result<(), ApiError> {
    match media_type(headers) {
        Some(t) if t == "application/json" || t.ends_with("+json") => Ok(()),
        Some(t) => Err(ApiError::unsupported(format!(
            "Content-Type {t} is not accepted here; send application/json"
        ))),
        None => Err(ApiError::unsupported(
            "missing Content-Type; send application/json",
        )),
    }
}

/// Parses a JSON body into `T`; 400 naming the line, column and field serde reports.
pub fn parse_json<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    serde_json::from_slice(bytes)
        .map_err(|err| ApiError::bad_request(format!("invalid JSON body: {err}")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;

    fn headers(ct: &str) -> HeaderMap {
        let mut h = HeaderMap::new();
        h.insert(header::CONTENT_TYPE, HeaderValue::from_str(ct).unwrap());
        h
    }

    #[test]
    fn media_type_drops_parameters_and_case() {
        assert_eq!(
            media_type(&headers("Model/OBJ; charset=utf-8")).as_deref(),
            Some("model/obj")
        );
        assert_eq!(media_type(&headers("  ;x=1")), None);
        assert_eq!(media_type(&HeaderMap::new()), None);
    }

    #[test]
    fn json_is_required_for_json_routes() {
        assert!(require_json(&headers("application/json; charset=utf-8")).is_ok());
        assert!(require_json(&headers("application/vnd.x+json")).is_ok());
        let err = require_json(&headers("text/plain")).unwrap_err();
        assert_eq!(err.status().as_u16(), 415);
        assert!(err.message().contains("text/plain"));
        assert_eq!(
            require_json(&HeaderMap::new())
                .unwrap_err()
                .status()
                .as_u16(),
            415
        );
    }

    #[tokio::test]
    async fn body_over_the_limit_is_413_and_under_is_read() {
        let t = Duration::from_secs(5);
        let budget = BodyBudget::new(1 << 20);
        let ok = read_body(Body::from(vec![1u8; 10]), 10, t, &budget)
            .await
            .unwrap();
        assert_eq!(ok.bytes.len(), 10);
        assert_eq!(budget.held(), 10);
        drop(ok);
        assert_eq!(budget.held(), 0);
        let err = read_body(Body::from(vec![1u8; 11]), 10, t, &budget)
            .await
            .unwrap_err();
        assert_eq!(err.status().as_u16(), 413);
        // A limit applied by an outer layer (streamed body, no length known) is still 413.
        let inner = http_body_util::Limited::new(Body::from(vec![0u8; 100]), 50);
        let err = read_body(Body::new(inner.map_err(axum::Error::new)), 1000, t, &budget)
            .await
            .unwrap_err();
        assert_eq!(err.status().as_u16(), 413);
        // Over the budget of bodies held at once: 503 while another body holds it.
        let small = BodyBudget::new(15);
        let first = read_body(Body::from(vec![1u8; 10]), 100, t, &small)
            .await
            .unwrap();
        let err = read_body(Body::from(vec![1u8; 10]), 100, t, &small)
            .await
            .unwrap_err();
        assert_eq!(err.status().as_u16(), 503);
        drop(first);
        assert!(
            read_body(Body::from(vec![1u8; 10]), 100, t, &small)
                .await
                .is_ok()
        );
    }

    #[test]
    fn bad_json_names_the_problem() {
        #[derive(serde::Deserialize, Debug)]
        #[allow(dead_code)]
        struct T {
            x: f64,
        }
        let err = parse_json::<T>(br#"{"x": "a"}"#).unwrap_err();
        assert_eq!(err.status().as_u16(), 400);
        assert!(err.message().contains("line 1"), "{}", err.message());
    }
}
