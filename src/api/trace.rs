//! The `lensfit trace` contract: one JSON request per line in, one JSON answer per
//! line out.
//!
//! In: `{"lens": {"rho1", "rho2", "thickness", "ior", "aperture"?}, "ray": {"height":
//! [x, y], "direction": [dx, dy, dz]}, "model": "exact" | "paraxial"}` — the ray in the
//! lens frame, through `(x, y, 0)`, with `dz > 0` (the direction is normalised);
//! `model` defaults to `exact`; `aperture` may be absent or `null` for none. Unknown
//! fields inside `lens` and `ray` are refused (a misspelt `aperture` must not pass
//! silently); unknown top-level fields are ignored.
//!
//! Out: `{"status": "ok" | "tir" | "miss", "height": [x, y], "direction": [dx, dy, dz]}`
//! with the meaning of [`crate::optics::trace::TraceResult`]; a line that cannot be
//! parsed or validated answers `{"error": "…"}` and the stream goes on.
//!
//! [`stream`] runs the whole loop over any reader and writer without allocating per line
//! beyond serde's parse.

use std::io::{self, BufRead, Write};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::math::{Vec2, Vec3};
use crate::optics::ThickLens;
use crate::optics::trace::{Model, Ray, Status, TraceOptions, TraceResult, trace};

/// The longest request line [`stream`] accepts, in bytes.
pub const MAX_LINE_BYTES: usize = 1 << 20;

/// One request line.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
pub struct TraceRequest {
    /// The lens prescription.
    pub lens: LensSpec,
    /// The ray, in the lens frame.
    pub ray: RaySpec,
    /// The refraction model (default `exact`).
    #[serde(default)]
    pub model: ModelSpec,
}

/// The lens of a [`TraceRequest`].
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LensSpec {
    /// Curvature of surface 1.
    pub rho1: f64,
    /// Curvature of surface 2.
    pub rho2: f64,
    /// Vertex-to-vertex thickness.
    pub thickness: f64,
    /// Index of refraction.
    pub ior: f64,
    /// Semi-aperture, or none.
    #[serde(default)]
    pub aperture: Option<f64>,
}

/// The ray of a [`TraceRequest`].
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RaySpec {
    /// Where the ray crosses `z = 0`.
    pub height: [f64; 2],
    /// Its direction (`dz > 0`; normalised on validation).
    pub direction: [f64; 3],
}

/// The `model` of a [`TraceRequest`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelSpec {
    /// Exact vector Snell through both caps.
    #[default]
    Exact,
    /// Eq. 8.
    Paraxial,
}

/// The `status` of a [`TraceReply`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum StatusSpec {
    /// The ray left the lens.
    Ok,
    /// Total internal reflection.
    Tir,
    /// The ray does not cross the lens.
    Miss,
}

/// One answer line.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
pub struct TraceReply {
    /// Ok, Tir or Miss.
    pub status: StatusSpec,
    /// Where the exit line crosses `z = thickness`.
    pub height: [f64; 2],
    /// The unit exit direction.
    pub direction: [f64; 3],
}

/// The answer to a line that could not be served.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
pub struct ErrorReply {
    /// What was wrong with the line.
    pub error: String,
}

impl TraceRequest {
    /// Lift the wire types into the library's: a validated lens, a validated (unit)
    /// ray, and the model.
    pub fn validate(&self) -> Result<(ThickLens, Ray, Model)> {
        let l = &self.lens;
        let lens = ThickLens {
            rho1: l.rho1,
            rho2: l.rho2,
            thickness: l.thickness,
            ior: l.ior,
            aperture: l.aperture,
        };
        lens.validate()?;
        let [x, y] = self.ray.height;
        let [dx, dy, dz] = self.ray.direction;
        let ray = Ray::try_new(Vec2::new(x, y), Vec3::new(dx, dy, dz))?;
        let model = match self.model {
            ModelSpec::Exact => Model::Exact,
            ModelSpec::Paraxial => Model::Paraxial,
        };
        Ok((lens, ray, model))
    }
}

impl From<&TraceResult> for TraceReply {
    fn from(r: &TraceResult) -> Self {
        TraceReply {
            status: match r.status {
                Status::Ok => StatusSpec::Ok,
                Status::Tir => StatusSpec::Tir,
                Status::Miss => StatusSpec::Miss,
            },
            height: [r.height.x, r.height.y],
            direction: [r.direction.x, r.direction.y, r.direction.z],
        }
    }
}

/// Parse one request line (without its newline).
pub fn parse_line(line: &[u8]) -> Result<TraceRequest> {
    if line.iter().all(u8::is_ascii_whitespace) {
        return Err(Error::Parse {
            format: "JSON",
            message: "empty line (one request per line expected)".into(),
        });
    }
    serde_json::from_slice(line).map_err(|e| Error::Parse {
        format: "JSON",
        message: e.to_string(),
    })
}

/// Serve one request line: parse, validate, trace.
///
/// ```
/// use lensfit::api::trace::{answer, StatusSpec};
/// let line = br#"{"lens": {"rho1": 1, "rho2": -1, "thickness": 0.2, "ior": 1.5},
///                 "ray": {"height": [0, 0.1], "direction": [0, 0, 1]}, "model": "exact"}"#;
/// let reply = answer(line).unwrap();
/// assert_eq!(reply.status, StatusSpec::Ok);
/// assert!(reply.direction[1] < 0.0);
/// ```
pub fn answer(line: &[u8]) -> Result<TraceReply> {
    let req = parse_line(line)?;
    let (lens, ray, model) = req.validate()?;
    let r = trace(&lens, &ray, model, &TraceOptions::default());
    let finite = r
        .height
        .iter()
        .chain(r.direction.iter())
        .all(|v| v.is_finite());
    if !finite {
        // Only reachable for inputs near the limits of f64 (heights ~1e300).
        return Err(Error::invalid(
            "ray",
            "the answer overflows f64: height or curvature too large to trace",
        ));
    }
    Ok(TraceReply::from(&r))
}

/// Append the answer to one request line to `out`, as one JSON line ending in `\n`:
/// the reply, or `{"error": "…"}`.
pub fn answer_line(line: &[u8], out: &mut Vec<u8>) {
    let written = match answer(line) {
        Ok(reply) => serde_json::to_writer(&mut *out, &reply),
        Err(e) => write_error(out, &e.to_string()),
    };
    if written.is_err() {
        // Serialising into a Vec cannot fail for these types; answer something valid anyway.
        out.extend_from_slice(br#"{"error":"internal: cannot serialise the answer"}"#);
    }
    out.push(b'\n');
}

fn write_error(out: &mut Vec<u8>, message: &str) -> serde_json::Result<()> {
    serde_json::to_writer(
        out,
        &ErrorReply {
            error: message.to_owned(),
        },
    )
}

/// Counts of a finished [`stream`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StreamSummary {
    /// Lines read (and answered).
    pub lines: u64,
    /// Lines answered with an error.
    pub errors: u64,
}

/// Answer every line of `input` on `output`, one line each, then flush. A line longer
/// than [`MAX_LINE_BYTES`] is answered with an error without being held in memory; a
/// trailing `\r` is ignored. Only I/O errors stop the stream.
pub fn stream<R: BufRead, W: Write>(mut input: R, mut output: W) -> io::Result<StreamSummary> {
    let mut line = Vec::with_capacity(4096);
    let mut out = Vec::with_capacity(4096);
    let mut summary = StreamSummary::default();
    while let Some(len) = read_line_limited(&mut input, &mut line, MAX_LINE_BYTES)? {
        summary.lines += 1;
        let start = out.len();
        if len > MAX_LINE_BYTES {
            answer_overlong(len, &mut out);
        } else {
            if line.last() == Some(&b'\r') {
                line.pop();
            }
            answer_line(&line, &mut out);
        }
        if out[start..].starts_with(br#"{"error""#) {
            summary.errors += 1;
        }
        if out.len() >= 1 << 16 {
            output.write_all(&out)?;
            out.clear();
        }
    }
    output.write_all(&out)?;
    output.flush()?;
    Ok(summary)
}

/// Append the answer to a request line of `len` bytes, more than [`MAX_LINE_BYTES`]
/// (of which only the first were kept), to `out`: an error line.
fn answer_overlong(len: usize, out: &mut Vec<u8>) {
    let e = Error::Parse {
        format: "JSON",
        message: format!("line of {len} bytes exceeds the limit of {MAX_LINE_BYTES} bytes"),
    };
    if write_error(out, &e.to_string()).is_err() {
        out.extend_from_slice(br#"{"error":"request line too long"}"#);
    }
    out.push(b'\n');
}

/// Read one line (without its `\n`) into `buf`, keeping at most `limit` bytes of it;
/// returns its full length, or `None` at end of input.
fn read_line_limited<R: BufRead>(
    r: &mut R,
    buf: &mut Vec<u8>,
    limit: usize,
) -> io::Result<Option<usize>> {
    buf.clear();
    let mut total = 0usize;
    let mut any = false;
    loop {
        let available = match r.fill_buf() {
            Ok(b) => b,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        };
        if available.is_empty() {
            return Ok(any.then_some(total));
        }
        any = true;
        let (len, found) = match available.iter().position(|&b| b == b'\n') {
            Some(i) => (i, true),
            None => (available.len(), false),
        };
        let room = limit.saturating_sub(buf.len());
        buf.extend_from_slice(&available[..len.min(room)]);
        total = total.saturating_add(len);
        r.consume(len + usize::from(found));
        if found {
            return Ok(Some(total));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(input: &str) -> (Vec<String>, StreamSummary) {
        let mut out = Vec::new();
        let s = stream(input.as_bytes(), &mut out).unwrap();
        let text = String::from_utf8(out).unwrap();
        (text.lines().map(str::to_owned).collect(), s)
    }

    const GOOD: &str = r#"{"lens":{"rho1":1,"rho2":-1,"thickness":0.2,"ior":1.5,"aperture":null},"ray":{"height":[0,0.1],"direction":[0,0,1]},"model":"paraxial"}"#;

    #[test]
    fn one_answer_per_line_and_errors_do_not_stop_the_stream() {
        let input = format!("{GOOD}\nnot json\n\n{GOOD}\r\n{GOOD}");
        let (lines, s) = run(&input);
        assert_eq!(lines.len(), 5);
        assert_eq!(
            s,
            StreamSummary {
                lines: 5,
                errors: 2
            }
        );
        assert!(
            lines[1].starts_with(r#"{"error":"cannot parse JSON"#),
            "{}",
            lines[1]
        );
        assert!(lines[2].contains("empty line"));
        assert_eq!(lines[0], lines[3]);
        assert_eq!(lines[0], lines[4]);
        let r: TraceReply = serde_json::from_str(&lines[0]).unwrap();
        assert_eq!(r.status, StatusSpec::Ok);
        // Paraxial: S' = γA = −0.9666… × 0.1.
        assert!((r.direction[1] + 0.096_666_666_666_666_67).abs() < 1e-16);
    }

    #[test]
    fn validation_names_the_field() {
        let cases = [
            (GOOD.replace(r#""ior":1.5"#, r#""ior":-1"#), "ior"),
            (
                GOOD.replace(r#""thickness":0.2"#, r#""thickness":-0.2"#),
                "thickness",
            ),
            (
                GOOD.replace(r#""aperture":null"#, r#""aperture":0"#),
                "aperture",
            ),
            (GOOD.replace("[0,0,1]", "[0,0,-1]"), "ray.direction"),
            (GOOD.replace("[0,0,1]", "[0,0]"), "invalid length 2"),
            (
                GOOD.replace(r#""aperture""#, r#""aperature""#),
                "unknown field `aperature`",
            ),
            (
                GOOD.replace(r#""paraxial""#, r#""fast""#),
                "unknown variant `fast`",
            ),
            (
                GOOD.replace(r#""rho1":1"#, r#""rho1":1e999"#),
                "number out of range",
            ),
            (GOOD.replace(r#""rho1":1,"#, ""), "missing field `rho1`"),
            (
                GOOD.replace("[0,0.1]", "[0,1e10]")
                    .replace(r#""rho1":1"#, r#""rho1":1e300"#),
                "overflows",
            ),
        ];
        for (line, needle) in cases {
            let e = answer(line.as_bytes()).unwrap_err().to_string();
            assert!(e.contains(needle), "{line}: {e}");
        }
    }

    #[test]
    fn model_defaults_to_exact_and_extra_top_level_fields_pass() {
        let line = GOOD.replace(r#","model":"paraxial""#, r#","id":17"#);
        let exact = answer(line.as_bytes()).unwrap();
        let explicit = answer(GOOD.replace("paraxial", "exact").as_bytes()).unwrap();
        assert_eq!(exact, explicit);
        let paraxial = answer(GOOD.as_bytes()).unwrap();
        assert_ne!(exact, paraxial);
    }

    #[test]
    fn overlong_lines_are_refused_without_stopping() {
        let long = format!("{{\"pad\":\"{}\"}}", "x".repeat(MAX_LINE_BYTES + 10));
        let input = format!("{long}\n{GOOD}\n");
        let (lines, s) = run(&input);
        assert_eq!(
            s,
            StreamSummary {
                lines: 2,
                errors: 1
            }
        );
        assert!(lines[0].contains("exceeds the limit"), "{}", lines[0]);
        assert!(lines[1].starts_with(r#"{"status":"ok""#));
    }

    /// Every magnitude gets `ok` or `tir` with a unit direction: an index whose square
    /// overflows (it used to answer `miss`), heights and curvatures near `f64::MAX`
    /// (they used to answer the direction `[-0, 0, 0]`).
    #[test]
    fn extreme_magnitudes_answer_tir_or_ok_with_a_unit_direction() {
        let line = |rho1: &str, ior: &str, h: &str, model: &str| {
            format!(
                r#"{{"lens":{{"rho1":{rho1},"rho2":-1,"thickness":0.2,"ior":{ior}}},"ray":{{"height":[0,{h}],"direction":[0,0.1,1]}},"model":"{model}"}}"#
            )
        };
        for (rho1, ior, h, model, want) in [
            ("1", "1e155", "0.1", "exact", StatusSpec::Tir),
            ("1", "1e300", "0.1", "exact", StatusSpec::Tir),
            ("1", "1.5", "1e155", "paraxial", StatusSpec::Tir),
            ("1e300", "1.5", "0.1", "paraxial", StatusSpec::Tir),
            ("1e300", "1.5", "1e-200", "paraxial", StatusSpec::Tir),
            ("1e300", "1.5", "0", "paraxial", StatusSpec::Ok),
        ] {
            let l = line(rho1, ior, h, model);
            let r = answer(l.as_bytes()).unwrap_or_else(|e| panic!("{l}: {e}"));
            assert_eq!(r.status, want, "{l}: {r:?}");
            let n = r.direction.iter().map(|c| c * c).sum::<f64>().sqrt();
            assert!((n - 1.0).abs() < 1e-12, "{l}: {r:?}");
        }
    }

    #[test]
    fn invalid_utf8_is_an_error_line() {
        let mut input = b"\xff\xfe{\n".to_vec();
        input.extend_from_slice(GOOD.as_bytes());
        let mut out = Vec::new();
        let s = stream(&input[..], &mut out).unwrap();
        assert_eq!(
            s,
            StreamSummary {
                lines: 2,
                errors: 1
            }
        );
    }
}
