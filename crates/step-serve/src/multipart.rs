//! `multipart/form-data` plan requests (`curl -F image=@I.png -F steps=@A.txt`): the
//! image as a file part, every other field of [`crate::PlanRequest`] as a text part.
//!
//! A small reader of RFC 7578 bodies, enough for what clients send: the boundary from
//! the `Content-Type`, parts split on `--boundary`, each with its headers (the field
//! name from `Content-Disposition`) and its bytes. The whole body is already bounded by
//! the body cap, so the reader works on the buffered bytes.

use base64::Engine as _;

use crate::error::ApiError;
use crate::plan::{PlanRequest, Steps};

/// The boundary of a `multipart/form-data` content type, if it is one.
pub(crate) fn boundary(content_type: &str) -> Option<String> {
    let (kind, params) = content_type.split_once(';')?;
    if !kind.trim().eq_ignore_ascii_case("multipart/form-data") {
        return None;
    }
    params.split(';').find_map(|p| {
        let (k, v) = p.split_once('=')?;
        k.trim()
            .eq_ignore_ascii_case("boundary")
            .then(|| v.trim().trim_matches('"').to_string())
    })
}

fn find(hay: &[u8], needle: &[u8], from: usize) -> Option<usize> {
    if needle.is_empty() || from > hay.len() {
        return None;
    }
    hay.get(from..)?
        .windows(needle.len())
        .position(|w| w == needle)
        .map(|p| p + from)
}

/// The parts of `body`: (field name, bytes).
fn parts(body: &[u8], boundary: &str) -> Result<Vec<(String, Vec<u8>)>, ApiError> {
    let bad = |m: &str| ApiError::bad_request(format!("multipart body: {m}"));
    let delim = format!("--{boundary}");
    let mut at = find(body, delim.as_bytes(), 0).ok_or_else(|| bad("no boundary"))?;
    let mut out = Vec::new();
    loop {
        at += delim.len();
        if body.get(at..at + 2) == Some(b"--") {
            return Ok(out);
        }
        // Past the CRLF after the delimiter: the part's headers, a blank line, its bytes.
        let start = at + 2;
        let head_end =
            find(body, b"\r\n\r\n", start).ok_or_else(|| bad("a part without headers"))?;
        let head = String::from_utf8_lossy(body.get(start..head_end).unwrap_or_default());
        let next_delim = format!("\r\n{delim}");
        let end = find(body, next_delim.as_bytes(), head_end + 4)
            .ok_or_else(|| bad("a part without its closing boundary"))?;
        let name = head
            .lines()
            .find(|l| l.to_ascii_lowercase().starts_with("content-disposition:"))
            .and_then(|l| {
                l.split(';').find_map(|p| {
                    let (k, v) = p.split_once('=')?;
                    (k.trim() == "name").then(|| v.trim().trim_matches('"').to_string())
                })
            })
            .ok_or_else(|| bad("a part without a name"))?;
        out.push((
            name,
            body.get(head_end + 4..end).unwrap_or_default().to_vec(),
        ));
        at = end + 2;
    }
}

/// The plan request of a multipart body.
pub(crate) fn plan_request(body: &[u8], boundary: &str) -> Result<PlanRequest, ApiError> {
    let mut req = PlanRequest::default();
    for (name, bytes) in parts(body, boundary)? {
        let text = || {
            String::from_utf8(bytes.clone())
                .map(|s| s.trim().to_string())
                .map_err(|_| ApiError::bad_request(format!("{name}: not UTF-8 text")))
        };
        let number = |t: String| {
            t.parse::<u64>()
                .map_err(|_| ApiError::bad_request(format!("{name}: `{t}` is not a whole number")))
        };
        match name.as_str() {
            "image" => {
                req.image_png_base64 =
                    Some(base64::engine::general_purpose::STANDARD.encode(&bytes));
            }
            "image_png_base64" => req.image_png_base64 = Some(text()?),
            "steps" => req.steps = Some(Steps::Lines(text()?)),
            "instance" => req.instance = Some(text()?),
            "method" => req.method = Some(text()?),
            "model" => req.model = Some(text()?),
            "schedule" => req.schedule = Some(text()?),
            "propagation" => req.propagation = Some(text()?),
            "state_text" => req.state_text = Some(text()?),
            "state_estimation" => req.state_estimation = Some(text()?),
            "completion" => {
                req.completion = Some(u32::try_from(number(text()?)?).unwrap_or(u32::MAX))
            }
            "rollouts" => req.rollouts = Some(u32::try_from(number(text()?)?).unwrap_or(u32::MAX)),
            "seed" => req.seed = Some(number(text()?)?),
            other => {
                return Err(ApiError::bad_request(format!(
                    "multipart body: unknown field `{other}`"
                )));
            }
        }
    }
    Ok(req)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_file_and_text_parts() {
        let b = "XyZ";
        let body = format!(
            "--{b}\r\nContent-Disposition: form-data; name=\"steps\"\r\n\r\nLeft: Idle | Right: Idle\nLeft: Pick block 1 | Right: Idle\n\r\n\
             --{b}\r\nContent-Disposition: form-data; name=\"image\"; filename=\"i.png\"\r\nContent-Type: image/png\r\n\r\n\x01\x02\r\n\
             --{b}\r\nContent-Disposition: form-data; name=\"rollouts\"\r\n\r\n2\r\n--{b}--\r\n"
        );
        assert_eq!(
            boundary("multipart/form-data; boundary=XyZ").as_deref(),
            Some("XyZ")
        );
        assert_eq!(boundary("application/json"), None);
        let r = plan_request(body.as_bytes(), b).unwrap();
        assert_eq!(r.rollouts, Some(2));
        assert_eq!(r.image_png_base64.as_deref(), Some("AQI="));
        assert!(matches!(r.steps, Some(Steps::Lines(ref s)) if s.lines().count() == 2));
        let e = plan_request(
            format!("--{b}\r\nContent-Disposition: form-data; name=\"x\"\r\n\r\n1\r\n--{b}--")
                .as_bytes(),
            b,
        )
        .unwrap_err();
        assert!(e.message.contains("unknown field `x`"));
        assert!(plan_request(b"garbage", b).is_err());
    }
}
