//! Reading a `multipart/x-mixed-replace` JPEG stream: the HTTP response head, then one part at
//! a time.
//!
//! The reader trusts nothing on the wire. A part's end is found by the next boundary line, not
//! by its `Content-Length` (which may lie); the length, where given, only says where the JPEG
//! inside the part ends. Whatever is wrong with a part (not a JPEG, cut short, larger than the
//! limit, bytes that belong to no part) is a [`Skip`] the caller counts, and the reader goes on
//! at the next boundary. Only a broken connection or a stream that is not an MJPEG stream at
//! all is a [`StreamError`].

use std::io::BufRead;
use std::time::SystemTime;
use thiserror::Error;

/// The longest line of a response head or a part's headers.
const MAX_LINE: usize = 8 * 1024;

/// The most header lines of a response head or part.
const MAX_HEADERS: usize = 64;

/// Why a stream cannot go on (reconnect).
#[derive(Debug, Error)]
pub enum StreamError {
    /// The connection failed or was closed.
    #[error("connection: {0}")]
    Io(#[from] std::io::Error),
    /// The server ended the stream (closing boundary or end of file).
    #[error("the server ended the stream")]
    Ended,
    /// The response is not an MJPEG stream.
    #[error("not an MJPEG stream: {0}")]
    Http(String),
}

/// Why a part was skipped.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SkipReason {
    /// Its `Content-Type` is not `image/jpeg`, or its bytes do not start a JPEG.
    NotJpeg(String),
    /// The JPEG is cut short (no end-of-image marker).
    Truncated,
    /// Larger than the limit.
    TooLarge,
    /// Bytes between parts that belong to none (a wrong boundary, junk).
    Stray,
    /// Its headers are malformed.
    BadHeaders(String),
}

/// A part that was skipped, and how many bytes of the stream went with it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Skip {
    /// Why.
    pub reason: SkipReason,
    /// Bytes skipped.
    pub bytes: u64,
}

impl std::fmt::Display for Skip {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.reason {
            SkipReason::NotJpeg(what) => write!(f, "a part that is not a JPEG ({what})"),
            SkipReason::Truncated => write!(f, "a JPEG cut short"),
            SkipReason::TooLarge => write!(f, "a part over the size limit"),
            SkipReason::Stray => write!(f, "bytes that belong to no part (a wrong boundary?)"),
            SkipReason::BadHeaders(why) => write!(f, "a part with malformed headers ({why})"),
        }?;
        write!(f, ", {} bytes", self.bytes)
    }
}

/// One JPEG of the stream.
#[derive(Debug, Clone, Copy)]
pub struct Part<'a> {
    /// The JPEG's bytes (from its start-of-image to its end-of-image marker).
    pub jpeg: &'a [u8],
    /// The camera's own timestamp of the frame (`X-Timestamp`: seconds since the Unix epoch,
    /// with decimals, as mjpg-streamer writes it), if the part carries one.
    pub timestamp: Option<SystemTime>,
}

/// What the next read gave.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Event {
    /// A JPEG: [`StreamReader::part`] gives it.
    Part,
    /// A part skipped.
    Skipped(Skip),
}

/// The parts of one MJPEG response, read from `R` (a buffered connection).
#[derive(Debug)]
pub struct StreamReader<R> {
    reader: R,
    /// `--BOUNDARY`.
    delimiter: Vec<u8>,
    max_part: usize,
    /// The body of the part being read, reused.
    body: Vec<u8>,
    /// A line, reused.
    line: Vec<u8>,
    /// A skip found while reading the part returned last.
    pending: Option<Skip>,
    /// The next read must first find a boundary line (false right after one was consumed).
    seek: bool,
    /// Where in `body` the last part's JPEG is.
    jpeg: std::ops::Range<usize>,
    /// The last part's timestamp.
    timestamp: Option<SystemTime>,
}

/// Reads one line (up to and without its `\n`, and a `\r` before it) into `line`; a longer line
/// than `MAX_LINE` is consumed but truncated. Returns the bytes consumed (0 at the end).
fn read_line<R: BufRead>(reader: &mut R, line: &mut Vec<u8>) -> std::io::Result<usize> {
    line.clear();
    let mut consumed = 0;
    loop {
        let buf = reader.fill_buf()?;
        if buf.is_empty() {
            break;
        }
        let (take, done) = match memchr::memchr(b'\n', buf) {
            Some(i) => (i + 1, true),
            None => (buf.len(), false),
        };
        let room = MAX_LINE.saturating_sub(line.len());
        line.extend_from_slice(&buf[..take.min(room)]);
        reader.consume(take);
        consumed += take;
        if done {
            break;
        }
    }
    while matches!(line.last(), Some(b'\n' | b'\r')) {
        line.pop();
    }
    Ok(consumed)
}

/// The boundary of a `Content-Type: multipart/x-mixed-replace; boundary=...` value.
pub fn boundary_of(content_type: &str) -> Option<String> {
    let mut fields = content_type.split(';');
    let kind = fields.next()?.trim();
    if !kind.eq_ignore_ascii_case("multipart/x-mixed-replace") {
        return None;
    }
    fields.find_map(|f| {
        let (k, v) = f.split_once('=')?;
        k.trim()
            .eq_ignore_ascii_case("boundary")
            .then(|| v.trim().trim_matches('"').to_owned())
            .filter(|b| !b.is_empty())
    })
}

/// Parses an `X-Timestamp` value (seconds since the Unix epoch, up to nine decimals).
pub fn parse_timestamp(value: &str) -> Option<SystemTime> {
    let value = value.trim();
    let (secs, frac) = value.split_once('.').unwrap_or((value, ""));
    let digits = |s: &str| !s.is_empty() && s.len() <= 11 && s.bytes().all(|b| b.is_ascii_digit());
    if !digits(secs) || !(frac.is_empty() || (digits(frac) && frac.len() <= 9)) {
        return None;
    }
    let secs: u64 = secs.parse().ok()?;
    let nanos: u32 = if frac.is_empty() {
        0
    } else {
        frac.parse::<u32>().ok()? * 10u32.pow(9 - frac.len() as u32)
    };
    Some(SystemTime::UNIX_EPOCH + std::time::Duration::new(secs, nanos))
}

/// Formats a time as an `X-Timestamp` value (seconds with microseconds).
pub fn format_timestamp(t: SystemTime) -> String {
    let d = t.duration_since(SystemTime::UNIX_EPOCH).unwrap_or_default();
    format!("{}.{:06}", d.as_secs(), d.subsec_micros())
}

/// Reads header lines up to the empty one; returns them as one block ending in `\r\n\r\n`.
fn read_head<R: BufRead>(
    reader: &mut R,
    line: &mut Vec<u8>,
    block: &mut Vec<u8>,
) -> Result<(), StreamError> {
    block.clear();
    for _ in 0..=MAX_HEADERS + 1 {
        if read_line(reader, line)? == 0 {
            return Err(StreamError::Ended);
        }
        if line.is_empty() {
            block.extend_from_slice(b"\r\n");
            return Ok(());
        }
        block.extend_from_slice(line);
        block.extend_from_slice(b"\r\n");
    }
    Err(StreamError::Http(format!(
        "more than {MAX_HEADERS} header lines"
    )))
}

impl<R: BufRead> StreamReader<R> {
    /// Reads the HTTP response head from `reader` and checks that it starts an MJPEG stream.
    pub fn new(mut reader: R, max_part_bytes: usize) -> Result<Self, StreamError> {
        let mut line = Vec::new();
        let mut block = Vec::new();
        read_head(&mut reader, &mut line, &mut block)?;
        let mut headers = [httparse::EMPTY_HEADER; MAX_HEADERS];
        let mut response = httparse::Response::new(&mut headers);
        match response.parse(&block) {
            Ok(httparse::Status::Complete(_)) => {}
            Ok(httparse::Status::Partial) => {
                return Err(StreamError::Http("incomplete response head".into()));
            }
            Err(e) => return Err(StreamError::Http(format!("bad response head: {e}"))),
        }
        let code = response.code.unwrap_or(0);
        if code != 200 {
            return Err(StreamError::Http(format!(
                "status {code} {}",
                response.reason.unwrap_or("")
            )));
        }
        let content_type = response
            .headers
            .iter()
            .find(|h| h.name.eq_ignore_ascii_case("content-type"))
            .map(|h| String::from_utf8_lossy(h.value).into_owned())
            .ok_or_else(|| StreamError::Http("no Content-Type".into()))?;
        let boundary = boundary_of(&content_type).ok_or_else(|| {
            StreamError::Http(format!(
                "Content-Type {content_type:?}, not multipart/x-mixed-replace with a boundary"
            ))
        })?;
        // Some cameras declare `boundary=--X` and write `--X` lines: the delimiter is what
        // the lines hold either way.
        let delimiter = if boundary.starts_with("--") {
            boundary.into_bytes()
        } else {
            format!("--{boundary}").into_bytes()
        };
        Ok(Self {
            reader,
            delimiter,
            max_part: max_part_bytes,
            body: Vec::new(),
            line,
            pending: None,
            seek: true,
            jpeg: 0..0,
            timestamp: None,
        })
    }

    /// The JPEG the last [`Event::Part`] announced.
    pub fn part(&self) -> Part<'_> {
        Part {
            jpeg: &self.body[self.jpeg.clone()],
            timestamp: self.timestamp,
        }
    }

    /// The next part, or a skipped one.
    pub fn next_event(&mut self) -> Result<Event, StreamError> {
        if let Some(skip) = self.pending.take() {
            return Ok(Event::Skipped(skip));
        }
        if self.seek {
            // Up to the next boundary line: the line break after the last part is expected,
            // anything else is stray.
            let mut stray = 0u64;
            loop {
                let n = read_line(&mut self.reader, &mut self.line)?;
                if n == 0 {
                    return Err(StreamError::Ended);
                }
                if self.line.starts_with(&self.delimiter) {
                    break;
                }
                if !self.line.is_empty() {
                    stray += n as u64;
                }
            }
            self.seek = false;
            if self.line[self.delimiter.len()..].starts_with(b"--") {
                return Err(StreamError::Ended);
            }
            if stray > 0 {
                return Ok(Event::Skipped(Skip {
                    reason: SkipReason::Stray,
                    bytes: stray,
                }));
            }
        }
        // The part's headers.
        let mut block = Vec::new();
        std::mem::swap(&mut block, &mut self.body);
        let head = read_head(&mut self.reader, &mut self.line, &mut block);
        let mut content_type = None;
        let mut content_length = None;
        let mut timestamp = None;
        let mut bad = None;
        if head.is_ok() {
            let mut headers = [httparse::EMPTY_HEADER; MAX_HEADERS];
            match httparse::parse_headers(&block, &mut headers) {
                Ok(httparse::Status::Complete((_, hs))) => {
                    for h in hs {
                        let value = String::from_utf8_lossy(h.value);
                        if h.name.eq_ignore_ascii_case("content-type") {
                            content_type = Some(value.trim().to_ascii_lowercase());
                        } else if h.name.eq_ignore_ascii_case("content-length") {
                            content_length = value.trim().parse::<usize>().ok();
                        } else if h.name.eq_ignore_ascii_case("x-timestamp") {
                            timestamp = parse_timestamp(&value);
                        }
                    }
                }
                Ok(httparse::Status::Partial) => bad = Some("incomplete".to_owned()),
                Err(e) => bad = Some(e.to_string()),
            }
        }
        std::mem::swap(&mut block, &mut self.body);
        head?;
        // The body: as long as its length says (the part is complete as soon as its bytes
        // are in), else up to the next boundary line.
        let (len, over) = match content_length {
            Some(n) if n <= self.max_part => {
                self.body.resize(n, 0);
                std::io::Read::read_exact(&mut self.reader, &mut self.body)?;
                self.seek = true;
                (n, 0)
            }
            Some(n) => {
                let skipped = std::io::copy(
                    &mut std::io::Read::take(&mut self.reader, n as u64),
                    &mut std::io::sink(),
                )?;
                if skipped < n as u64 {
                    return Err(StreamError::Ended);
                }
                self.seek = true;
                (0, n)
            }
            None => {
                let (len, over, closing) = self.read_body()?;
                // The boundary line is read; a closing one ends the stream at the next read.
                self.seek = closing;
                (len, over)
            }
        };
        let bytes = (len + over) as u64;
        if let Some(why) = bad {
            return Ok(Event::Skipped(Skip {
                reason: SkipReason::BadHeaders(why),
                bytes,
            }));
        }
        if over > 0 {
            return Ok(Event::Skipped(Skip {
                reason: SkipReason::TooLarge,
                bytes,
            }));
        }
        if let Some(ct) = &content_type {
            let mime = ct.split(';').next().unwrap_or("").trim();
            if mime != "image/jpeg" && mime != "image/jpg" {
                return Ok(Event::Skipped(Skip {
                    reason: SkipReason::NotJpeg(format!("Content-Type {mime}")),
                    bytes,
                }));
            }
        }
        let jpeg = &self.body[..len];
        if !jpeg.starts_with(&[0xFF, 0xD8]) {
            return Ok(Event::Skipped(Skip {
                reason: SkipReason::NotJpeg("no JPEG start-of-image marker".into()),
                bytes,
            }));
        }
        if !jpeg.ends_with(&[0xFF, 0xD9]) {
            return Ok(Event::Skipped(Skip {
                reason: SkipReason::Truncated,
                bytes,
            }));
        }
        self.jpeg = 0..jpeg.len();
        self.timestamp = timestamp;
        Ok(Event::Part)
    }

    /// Reads the part's body into `self.body` up to the next boundary line (consumed). Returns
    /// the body's length (without the line break before the boundary), the bytes dropped past
    /// the size limit, and whether the boundary was the closing one.
    fn read_body(&mut self) -> Result<(usize, usize, bool), StreamError> {
        self.body.clear();
        let d = self.delimiter.len();
        let mut over = 0usize;
        let found = loop {
            let buf = self.reader.fill_buf()?;
            if buf.is_empty() {
                return Err(StreamError::Ended);
            }
            let start = self.body.len().saturating_sub(d - 1);
            let n = buf.len();
            self.body.extend_from_slice(buf);
            if let Some(i) = memchr::memmem::find(&self.body[start..], &self.delimiter) {
                let at = start + i;
                // Give back what follows the delimiter to the reader: consume only up to it.
                let past = self.body.len() - (at + d);
                self.reader.consume(n - past);
                self.body.truncate(at);
                break at;
            }
            self.reader.consume(n);
            if self.body.len() > self.max_part + d {
                // Past the limit: keep only what may begin the delimiter.
                let keep = d - 1;
                let drop = self.body.len() - keep;
                over += drop;
                self.body.drain(..drop);
            }
        };
        // The rest of the boundary line: `--` closes the stream.
        read_line(&mut self.reader, &mut self.line)?;
        let closing = self.line.starts_with(b"--");
        let mut len = found;
        if self.body[..len].ends_with(b"\r\n") {
            len -= 2;
        } else if self.body[..len].ends_with(b"\n") {
            len -= 1;
        }
        if over > 0 {
            return Ok((0, over + len, closing));
        }
        Ok((len, 0, closing))
    }
}
