//! Extractors that answer in CONTRACT's error shape.

use axum::body::Bytes;
use axum::extract::rejection::JsonRejection;
use axum::extract::{FromRequest, Request};
use axum::http::{HeaderMap, header};
use axum::response::{IntoResponse, Response};
use serde::de::DeserializeOwned;

use super::error::ApiError;

/// `axum::Json`, with its rejections turned into [`ApiError`]s (malformed JSON is a 400).
///
/// A body sent as plain `application/json` is parsed by `serde_json` directly. `axum::Json`
/// parses through `serde_path_to_error`, which copies the name of every object key it passes
/// into a fresh `String` so that an error can name the bad field's path: on a 100 000-item
/// compensation batch that is ~1.4 M allocations. Here axum's parser runs only when the fast
/// parse failed, to word the error exactly as before (with the path); any other content type
/// goes to `axum::Json` unchanged, so acceptance and rejections are the same as axum's.
#[derive(Debug, Clone, Copy, Default)]
pub struct ApiJson<T>(pub T);

fn is_plain_json(headers: &HeaderMap) -> bool {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.eq_ignore_ascii_case("application/json"))
}

impl<T, S> FromRequest<S> for ApiJson<T>
where
    T: DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        if !is_plain_json(req.headers()) {
            let axum::Json(value) = axum::Json::<T>::from_request(req, state).await?;
            return Ok(Self(value));
        }
        let bytes = Bytes::from_request(req, state)
            .await
            .map_err(JsonRejection::from)?;
        Self::from_bytes(&bytes)
    }
}

impl<T: DeserializeOwned> ApiJson<T> {
    /// Parse a body already read as `application/json`.
    pub fn from_bytes(bytes: &Bytes) -> Result<Self, ApiError> {
        match serde_json::from_slice(bytes) {
            Ok(value) => Ok(Self(value)),
            Err(_) => {
                let axum::Json(value) = axum::Json::<T>::from_bytes(bytes)?;
                Ok(Self(value))
            }
        }
    }
}

impl<T: serde::Serialize> IntoResponse for ApiJson<T> {
    fn into_response(self) -> Response {
        axum::Json(self.0).into_response()
    }
}

/// A body read as [`ApiJson`] reads it, except that a large one is parsed off the async
/// workers, by `parallel` first (two threads; its `None` leaves the body to the ordinary
/// parse, which gives the answer, or the error worded as always).
pub(super) async fn large_json<T, S>(
    req: Request,
    state: &S,
    parallel: fn(&[u8]) -> Option<T>,
) -> Result<T, ApiError>
where
    T: DeserializeOwned + Send + 'static,
    S: Send + Sync,
{
    if !is_plain_json(req.headers()) {
        let axum::Json(value) = axum::Json::<T>::from_request(req, state).await?;
        return Ok(value);
    }
    let bytes = Bytes::from_request(req, state)
        .await
        .map_err(JsonRejection::from)?;
    if bytes.len() < PARALLEL_PARSE_BYTES {
        return ApiJson::from_bytes(&bytes).map(|ApiJson(value)| value);
    }
    tokio::task::spawn_blocking(move || match parallel(&bytes) {
        Some(value) => Ok(value),
        None => ApiJson::from_bytes(&bytes).map(|ApiJson(value)| value),
    })
    .await
    .map_err(|e| ApiError::internal(format!("parsing task failed: {e}")))?
}

/// Bodies below this size are parsed on one thread, on the request's task.
pub(super) const PARALLEL_PARSE_BYTES: usize = 1 << 20;

/// The elements of `{"<key>": [e, e, ...]}` (nothing else in the object), parsed on two
/// threads; `None` when the body has another shape or does not parse, and the caller's
/// ordinary parse then gives the answer (or the error, worded as always).
///
/// The second thread guesses an element boundary near the middle (`},{` after the midpoint)
/// and parses from there, while the first parses from the start. The guess is used only if
/// the first thread's parse ends an element exactly there, so the result is always what a
/// sequential parse gives: a guess inside a string merely wastes the second thread's work.
pub(super) fn parallel_array_items<T>(body: &[u8], key: &str) -> Option<Vec<T>>
where
    T: DeserializeOwned + Send,
{
    if body.len() < PARALLEL_PARSE_BYTES {
        return None;
    }
    let first = after_tokens(body, 0, &[b"{", b"\"", key.as_bytes(), b"\"", b":", b"["])?;
    parallel_elements(body, first)
}

/// The batch id and items of `{"batch_id": "…", "<key>": [e, e, ...]}` (these two members,
/// in this order, as `alfe simulate` and `alfe ingest` send them), the items parsed on two
/// threads as [`parallel_array_items`] does; `None` for any other shape, left to the
/// caller's ordinary parse.
pub(super) fn parallel_batch<T>(body: &[u8], key: &str) -> Option<(String, Vec<T>)>
where
    T: DeserializeOwned + Send,
{
    if body.len() < PARALLEL_PARSE_BYTES {
        return None;
    }
    let pos = skip_ws(body, after_tokens(body, 0, &[b"{", b"\"batch_id\"", b":"])?);
    let mut stream = serde_json::Deserializer::from_slice(body.get(pos..)?).into_iter::<String>();
    let batch_id = stream.next()?.ok()?;
    let pos = pos + stream.byte_offset();
    let first = after_tokens(body, pos, &[b",", b"\"", key.as_bytes(), b"\"", b":", b"["])?;
    Some((batch_id, parallel_elements(body, first)?))
}

/// The offset after `tokens`, each preceded by optional whitespace, from `pos`.
fn after_tokens(body: &[u8], mut pos: usize, tokens: &[&[u8]]) -> Option<usize> {
    for token in tokens {
        pos = skip_ws(body, pos);
        pos = pos.checked_add(token.len())?;
        if body.get(pos - token.len()..pos)? != *token {
            return None;
        }
    }
    Some(pos)
}

/// The elements of the array whose first element starts at `first`, which must be the
/// object's last member, on two threads.
fn parallel_elements<T>(body: &[u8], first: usize) -> Option<Vec<T>>
where
    T: DeserializeOwned + Send,
{
    let guess = memchr_sub(body, body.len() / 2, b"},{").map(|i| i + 2);
    std::thread::scope(|scope| {
        let second = guess.map(|g| scope.spawn(move || parse_elements::<T>(body, g, None)));
        let (mut items, mut end) = parse_elements::<T>(body, first, guess)?;
        // With no guess, or a wrong one, the first thread has already finished the array.
        if let (Some(handle), Some(g)) = (second, guess)
            && end == g
        {
            let rest;
            (rest, end) = handle.join().ok()??;
            items.extend(rest);
        }
        closes_object(body, end).then_some(items)
    })
}

/// Parse comma-separated elements from `pos` until the array's `]` (answering the offset
/// after it) or until an element ends exactly at `stop` (answering `stop`, at its comma).
fn parse_elements<T: DeserializeOwned>(
    body: &[u8],
    mut pos: usize,
    stop: Option<usize>,
) -> Option<(Vec<T>, usize)> {
    let mut items = Vec::new();
    pos = skip_ws(body, pos);
    if body.get(pos) == Some(&b']') {
        return Some((items, pos + 1));
    }
    loop {
        let mut stream = serde_json::Deserializer::from_slice(&body[pos..]).into_iter::<T>();
        items.push(stream.next()?.ok()?);
        pos += stream.byte_offset();
        pos = skip_ws(body, pos);
        match body.get(pos) {
            Some(b',') if stop == Some(pos + 1) => return Some((items, pos + 1)),
            Some(b',') => pos += 1,
            Some(b']') => return Some((items, pos + 1)),
            _ => return None,
        }
        if stop.is_some_and(|s| pos > s) {
            // Past the guess without ending an element there: finish sequentially.
            let (rest, end) = parse_elements(body, pos, None)?;
            items.extend(rest);
            return Some((items, end));
        }
    }
}

/// Whether only `}` and whitespace follow `pos`.
fn closes_object(body: &[u8], pos: usize) -> bool {
    let pos = skip_ws(body, pos);
    body.get(pos) == Some(&b'}') && skip_ws(body, pos + 1) == body.len()
}

fn skip_ws(body: &[u8], mut pos: usize) -> usize {
    while body
        .get(pos)
        .is_some_and(|b| matches!(b, b' ' | b'\n' | b'\r' | b'\t'))
    {
        pos += 1;
    }
    pos
}

/// The first occurrence of `needle` at or after `from`.
fn memchr_sub(haystack: &[u8], from: usize, needle: &[u8]) -> Option<usize> {
    haystack
        .get(from..)?
        .windows(needle.len())
        .position(|w| w == needle)
        .map(|i| i + from)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, serde::Deserialize)]
    struct Item {
        a: String,
    }

    fn body(items: &[&str]) -> Vec<u8> {
        let mut json = String::from("{ \"items\" : [");
        for (k, a) in items.iter().enumerate() {
            if k > 0 {
                json.push(',');
            }
            json.push_str(&format!("{{\"a\":\"{a}\"}}"));
        }
        json.push_str("] }\n");
        json.into_bytes()
    }

    fn sequential(bytes: &[u8]) -> Vec<Item> {
        #[derive(serde::Deserialize)]
        struct Doc {
            items: Vec<Item>,
        }
        serde_json::from_slice::<Doc>(bytes).unwrap().items
    }

    #[test]
    fn two_threads_give_what_one_gives() {
        let names: Vec<String> = (0..60_000).map(|k| format!("item {k}")).collect();
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        let bytes = body(&refs);
        assert!(bytes.len() > PARALLEL_PARSE_BYTES);
        let items: Vec<Item> = parallel_array_items(&bytes, "items").unwrap();
        assert_eq!(items, sequential(&bytes));
    }

    #[test]
    fn a_batch_id_before_the_items_is_read_too() {
        let names: Vec<String> = (0..60_000).map(|k| format!("item {k}")).collect();
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        let items = body(&refs);
        let mut bytes = b" {\"batch_id\" : \"b-\\u00e9\",".to_vec();
        bytes.extend_from_slice(&items[items.iter().position(|&b| b == b'"').unwrap()..]);
        let (batch_id, parsed): (String, Vec<Item>) = parallel_batch(&bytes, "items").unwrap();
        assert_eq!((batch_id.as_str(), parsed), ("b-é", sequential(&items)));
        // Another order, or another member, is left to the ordinary parse.
        let mut other = items[..items.len() - 3].to_vec();
        other.extend_from_slice(b", \"batch_id\": \"b\"}");
        assert!(parallel_batch::<Item>(&other, "items").is_none());
        let mut extra = bytes.clone();
        extra.splice(1..1, b"\"x\": 1, ".iter().copied());
        assert!(parallel_batch::<Item>(&extra, "items").is_none());
    }

    #[test]
    fn a_guess_inside_a_string_is_discarded() {
        // Every string holds `},{`, so the guessed boundary is inside one.
        let names: Vec<String> = (0..60_000).map(|k| format!("x}},{{y {k}")).collect();
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        let bytes = body(&refs);
        let items: Vec<Item> = parallel_array_items(&bytes, "items").unwrap();
        assert_eq!(items, sequential(&bytes));
    }

    #[test]
    fn other_shapes_are_left_to_the_ordinary_parse() {
        let names: Vec<String> = (0..60_000).map(|k| format!("{k}")).collect();
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        let good = String::from_utf8(body(&refs)).unwrap();
        let trailing_key = good.trim_end().trim_end_matches('}').to_owned() + ",\"pair\":\"ss12\"}";
        let other_key = good.replacen("\"items\"", "\"things\"", 1);
        let truncated = &good[..good.len() - 10];
        let bad_item = good.replacen("{\"a\":\"30000\"}", "{\"a\":30000}", 1);
        for text in [&trailing_key, &other_key, truncated, &bad_item] {
            assert!(parallel_array_items::<Item>(text.as_bytes(), "items").is_none());
        }
        assert!(
            parallel_array_items::<Item>(b"{\"items\":[]}", "items").is_none(),
            "small"
        );
    }
}
