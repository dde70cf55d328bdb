//! The service's one error type and its JSON shape.
//!
//! Every failure a client sees is `{"error": {"code": "…", "message": "…"}}` with a
//! status from a small, stable set of codes (see [`ApiError::code`]). Library errors
//! map through [`crate::Error::class`]; server-side failures answer a generic message
//! and carry their detail in a response extension that the request log prints, so
//! nothing internal leaks to the client.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use crate::error::{Error, ErrorClass};

/// An error answered to an HTTP client.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ApiError {
    status: StatusCode,
    message: String,
    /// Server-side detail for the log (never sent to the client).
    detail: Option<String>,
    /// Seconds after which a retry may succeed (`Retry-After`), for 503s.
    retry_after: Option<u32>,
}

/// The detail of a server-side failure, attached to the response for the request log.
#[derive(Clone, Debug)]
pub struct ErrorDetail(pub String);

#[derive(Serialize)]
struct Body<'a> {
    error: Inner<'a>,
}

#[derive(Serialize)]
struct Inner<'a> {
    code: &'a str,
    message: &'a str,
}

impl ApiError {
    /// An error with the given status and a message the client may read.
    pub fn new(status: StatusCode, message: impl Into<String>) -> ApiError {
        ApiError {
            status,
            message: message.into(),
            detail: None,
            retry_after: None,
        }
    }

    /// 400: the request cannot be read (syntax, bad parameter, bad field).
    pub fn bad_request(message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::BAD_REQUEST, message)
    }

    /// 413: the request (body, mesh, image) is larger than this server accepts.
    pub fn too_large(message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::PAYLOAD_TOO_LARGE, message)
    }

    /// 415: the body's `Content-Type` is not one this route reads.
    pub fn unsupported(message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::UNSUPPORTED_MEDIA_TYPE, message)
    }

    /// 503 with `Retry-After: 1`: the server is shedding load or ran out of time.
    pub fn unavailable(message: impl Into<String>) -> ApiError {
        ApiError {
            retry_after: Some(1),
            ..ApiError::new(StatusCode::SERVICE_UNAVAILABLE, message)
        }
    }

    /// 500 with a generic message; `detail` goes to the log only.
    pub fn internal(detail: impl Into<String>) -> ApiError {
        ApiError {
            detail: Some(detail.into()),
            ..ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "internal server error")
        }
    }

    /// The HTTP status.
    pub fn status(&self) -> StatusCode {
        self.status
    }

    /// The message sent to the client.
    pub fn message(&self) -> &str {
        &self.message
    }

    /// The stable machine-readable code for a status: `bad_request`, `not_found`,
    /// `method_not_allowed`, `request_timeout`, `payload_too_large`, `uri_too_long`,
    /// `headers_too_large`, `unsupported_media_type`,
    /// `unprocessable`, `internal`, `unavailable`, or `error` for any other status.
    pub fn code(&self) -> &'static str {
        code_for(self.status)
    }
}

/// The error code answered with `status` (see [`ApiError::code`]).
pub fn code_for(status: StatusCode) -> &'static str {
    match status {
        StatusCode::BAD_REQUEST => "bad_request",
        StatusCode::NOT_FOUND => "not_found",
        StatusCode::METHOD_NOT_ALLOWED => "method_not_allowed",
        StatusCode::REQUEST_TIMEOUT => "request_timeout",
        StatusCode::URI_TOO_LONG => "uri_too_long",
        StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE => "headers_too_large",
        StatusCode::PAYLOAD_TOO_LARGE => "payload_too_large",
        StatusCode::UNSUPPORTED_MEDIA_TYPE => "unsupported_media_type",
        StatusCode::UNPROCESSABLE_ENTITY => "unprocessable",
        StatusCode::INTERNAL_SERVER_ERROR => "internal",
        StatusCode::SERVICE_UNAVAILABLE => "unavailable",
        _ => "error",
    }
}

/// The `lensfit serve` flag that sets the limit a [`Error::TooLarge`] names, if one does.
fn limit_flag(err: &Error) -> Option<&'static str> {
    match err.limit_exceeded()? {
        "triangles" => Some("--max-triangles"),
        "vertices" => Some("--max-vertices"),
        "pixels" | "samples (width × height × spp)" => Some("--max-pixels"),
        _ => None,
    }
}

impl From<Error> for ApiError {
    fn from(err: Error) -> ApiError {
        let mut message = err.to_string();
        if let Some(flag) = limit_flag(&err) {
            message += &format!(" (set by the server's {flag})");
        }
        match err.class() {
            ErrorClass::Malformed => ApiError::bad_request(message),
            ErrorClass::TooLarge => ApiError::too_large(message),
            ErrorClass::Unsupported => ApiError::unsupported(message),
            ErrorClass::Unprocessable => ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, message),
            ErrorClass::Internal => ApiError::internal(message),
            ErrorClass::Unavailable => ApiError::unavailable(message),
        }
    }
}

/// The message a panic carried (`panic!` with a literal or a formatted string).
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> &str {
    payload
        .downcast_ref::<String>()
        .map(String::as_str)
        .or_else(|| payload.downcast_ref::<&str>().copied())
        .unwrap_or("(non-string panic payload)")
}

/// The JSON error body for `status` and `message`.
pub fn error_body(status: StatusCode, message: &str) -> Vec<u8> {
    let body = Body {
        error: Inner {
            code: code_for(status),
            message,
        },
    };
    // Serialising two strings into a Vec cannot fail; the fallback keeps the shape anyway.
    serde_json::to_vec(&body).unwrap_or_else(|_| {
        br#"{"error":{"code":"internal","message":"internal server error"}}"#.to_vec()
    })
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut response = (
            self.status,
            [(
                header::CONTENT_TYPE,
                HeaderValue::from_static("application/json"),
            )],
            error_body(self.status, &self.message),
        )
            .into_response();
        if let Some(secs) = self.retry_after {
            response
                .headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(secs));
        }
        if let Some(detail) = self.detail {
            response.extensions_mut().insert(ErrorDetail(detail));
        }
        response
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn library_classes_map_to_statuses() {
        let cases = [
            (
                Error::invalid("ior", "must be > 1"),
                StatusCode::BAD_REQUEST,
            ),
            (
                Error::TooLarge {
                    what: "triangles",
                    got: 10,
                    limit: 5,
                },
                StatusCode::PAYLOAD_TOO_LARGE,
            ),
            (
                Error::UnsupportedFormat("x".into()),
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ),
            (Error::EmptyMesh, StatusCode::UNPROCESSABLE_ENTITY),
            (
                Error::Io {
                    path: "/secret".into(),
                    source: std::io::Error::other("disk"),
                },
                StatusCode::INTERNAL_SERVER_ERROR,
            ),
        ];
        for (err, status) in cases {
            let api = ApiError::from(err);
            assert_eq!(api.status(), status, "{api:?}");
        }
    }

    #[test]
    fn internal_errors_hide_their_detail() {
        let api = ApiError::from(Error::Io {
            path: "/secret/path".into(),
            source: std::io::Error::other("disk"),
        });
        assert_eq!(api.message(), "internal server error");
        let response = api.into_response();
        let detail = response.extensions().get::<ErrorDetail>();
        assert!(detail.is_some_and(|d| d.0.contains("/secret/path")));
    }

    #[test]
    fn body_has_the_documented_shape() {
        let body = error_body(StatusCode::PAYLOAD_TOO_LARGE, "a \"quoted\" message");
        let v: serde_json::Value = serde_json::from_slice(&body).unwrap();
        assert_eq!(v["error"]["code"], "payload_too_large");
        assert_eq!(v["error"]["message"], "a \"quoted\" message");
        assert_eq!(v.as_object().map(|o| o.len()), Some(1));
    }
}
