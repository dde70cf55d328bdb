//! The service's own extractors, so every rejection (wrong content type, body too
//! large, unreadable body, bad query) has the one JSON error shape.

use std::error::Error as StdError;

use axum::body::{Body, Bytes};
use axum::http::{HeaderMap, header};
use http_body_util::LengthLimitError;

use super::error::ApiError;

/// The media type of a request (`type/subtype`, lower case, parameters dropped),
/// or `None` when the header is missing or not text.
pub fn media_type(headers: &HeaderMap) -> Option<String> {
    let value = headers.get(header::CONTENT_TYPE)?.to_str().ok()?;
    let essence = value.split(';').next().unwrap_or("").trim();
    (!essence.is_empty()).then(|| essence.to_ascii_lowercase())
}

/// Reads a whole body of at most `limit` bytes: 413 above it, 400 when the stream breaks.
pub async fn read_body(body: Body, limit: usize) -> Result<Bytes, ApiError> {
    axum::body::to_bytes(body, limit).await.map_err(|err| {
        if exceeds_limit(&err) {
            ApiError::too_large(format!(
                "request body is larger than the limit of {limit} bytes"
            ))
        } else {
            ApiError::bad_request(format!("cannot read the request body: {err}"))
        }
    })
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
    use http_body_util::BodyExt;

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
        let ok = read_body(Body::from(vec![1u8; 10]), 10).await.unwrap();
        assert_eq!(ok.len(), 10);
        let err = read_body(Body::from(vec![1u8; 11]), 10).await.unwrap_err();
        assert_eq!(err.status().as_u16(), 413);
        // A limit applied by an outer layer (streamed body, no length known) is still 413.
        let inner = http_body_util::Limited::new(Body::from(vec![0u8; 100]), 50);
        let err = read_body(Body::new(inner.map_err(axum::Error::new)), 1000)
            .await
            .unwrap_err();
        assert_eq!(err.status().as_u16(), 413);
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
