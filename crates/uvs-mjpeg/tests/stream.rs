//! The MJPEG reader on crafted streams (every kind of garbage the camera source must survive),
//! arbitrary bytes, and the client against the server across a lost connection.

use proptest::prelude::*;
use std::io::{BufReader, Cursor};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, SystemTime};
use uvs_mjpeg::*;

const HEAD: &str =
    "HTTP/1.0 200 OK\r\nContent-Type: multipart/x-mixed-replace; boundary=frame\r\n\r\n";

/// A fake JPEG of `n` bytes: start- and end-of-image markers around a filler.
fn jpeg(n: usize, fill: u8) -> Vec<u8> {
    let mut j = vec![fill; n.max(4)];
    j[..2].copy_from_slice(&[0xFF, 0xD8]);
    let l = j.len();
    j[l - 2..].copy_from_slice(&[0xFF, 0xD9]);
    j
}

fn part(boundary: &str, content_type: &str, body: &[u8], length: Option<usize>) -> Vec<u8> {
    let mut p = format!("--{boundary}\r\nContent-Type: {content_type}\r\n").into_bytes();
    if let Some(n) = length {
        p.extend_from_slice(format!("Content-Length: {n}\r\n").as_bytes());
    }
    p.extend_from_slice(b"X-Timestamp: 1700000000.250000\r\n\r\n");
    p.extend_from_slice(body);
    p.extend_from_slice(b"\r\n");
    p
}

/// Reads every event of `stream` through a buffer of `capacity`: parts as their fill byte and
/// length, skips as their reason.
fn events(stream: &[u8], capacity: usize, max_part: usize) -> (Vec<String>, String) {
    let reader = BufReader::with_capacity(capacity, Cursor::new(stream.to_vec()));
    let mut r = match StreamReader::new(reader, max_part) {
        Ok(r) => r,
        Err(e) => return (vec![], e.to_string()),
    };
    let mut seen = Vec::new();
    loop {
        match r.next_event() {
            Ok(Event::Part) => {
                let p = r.part();
                assert_eq!(
                    p.timestamp,
                    Some(SystemTime::UNIX_EPOCH + Duration::from_millis(1_700_000_000_250))
                );
                seen.push(format!("jpeg {} x{:02x}", p.jpeg.len(), p.jpeg[2]));
            }
            Ok(Event::Skipped(s)) => seen.push(format!("skip {:?}", s.reason)),
            Err(e) => return (seen, e.to_string()),
        }
    }
}

#[test]
fn good_parts_are_read_with_or_without_their_length_and_timestamp() {
    let mut s = HEAD.as_bytes().to_vec();
    s.extend(part("frame", "image/jpeg", &jpeg(1000, 1), Some(1000)));
    s.extend(part("frame", "image/jpeg", &jpeg(30, 2), None));
    s.extend(b"--frame--\r\n");
    for capacity in [7, 64, 8192] {
        let (seen, end) = events(&s, capacity, 1 << 20);
        assert_eq!(
            seen,
            ["jpeg 1000 x01", "jpeg 30 x02"],
            "capacity {capacity}"
        );
        assert_eq!(end, "the server ended the stream");
    }
}

#[test]
fn every_kind_of_garbage_is_skipped_and_the_stream_goes_on() {
    let mut s = HEAD.as_bytes().to_vec();
    s.extend(b"junk before the first boundary\r\n");
    s.extend(part("frame", "image/jpeg", &jpeg(100, 1), Some(100)));
    // A truncated JPEG: cut after 60 bytes, no end-of-image marker; with its length and
    // without.
    s.extend(part("frame", "image/jpeg", &jpeg(100, 2)[..60], Some(60)));
    s.extend(part("frame", "image/jpeg", &jpeg(100, 2)[..60], None));
    // A part under a wrong boundary: stray bytes after the good part before it.
    s.extend(part("frame", "image/jpeg", &jpeg(50, 3), Some(50)));
    s.extend(part("other", "image/jpeg", &jpeg(50, 9), Some(50)));
    // A 50 MB part over a 1 MiB limit.
    s.extend(part(
        "frame",
        "image/jpeg",
        &jpeg(50 << 20, 4),
        Some(50 << 20),
    ));
    // A part that is not a JPEG, by type and by its bytes.
    s.extend(part("frame", "text/plain", b"hello", Some(5)));
    s.extend(part("frame", "image/jpeg", b"GIF89a....", Some(10)));
    // Malformed headers.
    s.extend(b"--frame\r\nthis is not a header\r\n\r\nxx\r\n");
    s.extend(part("frame", "image/jpeg", &jpeg(70, 5), Some(70)));
    let (seen, end) = events(&s, 4096, 1 << 20);
    assert_eq!(
        seen,
        [
            "skip Stray",
            "jpeg 100 x01",
            "skip Truncated",
            "skip Truncated",
            "jpeg 50 x03",
            "skip Stray",
            "skip TooLarge",
            "skip NotJpeg(\"Content-Type text/plain\")",
            "skip NotJpeg(\"no JPEG start-of-image marker\")",
            "skip BadHeaders(\"invalid header name\")",
            "jpeg 70 x05",
        ]
    );
    assert_eq!(end, "the server ended the stream");
}

#[test]
fn a_length_that_lies_costs_the_part_after_it_too_and_the_stream_goes_on() {
    let mut s = HEAD.as_bytes().to_vec();
    s.extend(part("frame", "image/jpeg", &jpeg(60, 1), Some(100)));
    s.extend(part("frame", "image/jpeg", &jpeg(50, 2), Some(50)));
    s.extend(part("frame", "image/jpeg", &jpeg(50, 3), Some(50)));
    let (seen, _) = events(&s, 4096, 1 << 20);
    assert_eq!(seen, ["skip Truncated", "skip Stray", "jpeg 50 x03"]);
}

#[test]
fn responses_that_are_not_mjpeg_streams_are_named() {
    for (head, why) in [
        ("HTTP/1.1 404 Not Found\r\n\r\n", "status 404 Not Found"),
        (
            "HTTP/1.1 200 OK\r\nContent-Type: image/jpeg\r\n\r\n",
            "not multipart/x-mixed-replace",
        ),
        ("HTTP/1.1 200 OK\r\n\r\n", "no Content-Type"),
        ("SSH-2.0-OpenSSH\r\n\r\n", "bad response head"),
    ] {
        let (_, end) = events(head.as_bytes(), 64, 1024);
        assert!(end.contains(why), "{head:?}: {end}");
    }
}

#[test]
fn boundaries_are_taken_as_cameras_write_them() {
    assert_eq!(
        boundary_of("multipart/x-mixed-replace; boundary=\"myboundary\"").as_deref(),
        Some("myboundary")
    );
    assert_eq!(
        boundary_of("Multipart/X-Mixed-Replace;boundary=--ipcam").as_deref(),
        Some("--ipcam")
    );
    assert_eq!(boundary_of("multipart/x-mixed-replace"), None);
    assert_eq!(boundary_of("image/jpeg; boundary=x"), None);
    // A declared `--X` boundary written as `--X` lines.
    let mut s =
        b"HTTP/1.0 200 OK\r\nContent-Type: multipart/x-mixed-replace;boundary=--ipcam\r\n\r\n"
            .to_vec();
    s.extend(part("ipcam", "image/jpeg", &jpeg(40, 7), Some(40)));
    s.extend(part("ipcam", "image/jpeg", &jpeg(40, 8), Some(40)));
    let (seen, _) = events(&s, 512, 4096);
    assert_eq!(seen, ["jpeg 40 x07", "jpeg 40 x08"]);
}

#[test]
fn urls_are_split_or_refused() {
    let u = HttpUrl::parse("http://10.0.0.5:8080/video?x=1").unwrap();
    assert_eq!(
        (u.host.as_str(), u.port, u.path.as_str()),
        ("10.0.0.5", 8080, "/video?x=1")
    );
    let u = HttpUrl::parse("http://cam.local").unwrap();
    assert_eq!(
        (u.host.as_str(), u.port, u.path.as_str()),
        ("cam.local", 80, "/")
    );
    let u = HttpUrl::parse("http://[::1]:81/s").unwrap();
    assert_eq!((u.host.as_str(), u.port), ("::1", 81));
    for bad in [
        "https://x/",
        "http://",
        "http://u:p@x/",
        "http://x:99999/",
        "http://x/a b",
    ] {
        assert!(HttpUrl::parse(bad).is_err(), "{bad}");
    }
}

#[test]
fn timestamps_round_trip_to_the_microsecond() {
    let t = SystemTime::UNIX_EPOCH + Duration::from_micros(1_765_000_000_123_456);
    assert_eq!(parse_timestamp(&format_timestamp(t)), Some(t));
    assert_eq!(parse_timestamp("nan"), None);
    assert_eq!(parse_timestamp("-1"), None);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    /// Any bytes after a valid head: events or an end, never a panic; every part read is a
    /// whole JPEG within the limit.
    #[test]
    fn arbitrary_streams_never_panic(body in proptest::collection::vec(any::<u8>(), 0..2000),
                                     splice in proptest::collection::vec(0usize..2000, 0..6),
                                     capacity in 1usize..300) {
        let mut s = HEAD.as_bytes().to_vec();
        let mut b = body;
        // Boundary lines spliced in, so the reader gets past its first state.
        for at in splice {
            let at = at.min(b.len());
            b.splice(at..at, b"\r\n--frame\r\n".iter().copied());
        }
        s.extend(b);
        let reader = BufReader::with_capacity(capacity, Cursor::new(s));
        let mut r = StreamReader::new(reader, 512).unwrap();
        for _ in 0..10_000 {
            match r.next_event() {
                Ok(Event::Part) => {
                    let j = r.part().jpeg;
                    prop_assert!(j.len() <= 512 && j.starts_with(&[0xFF, 0xD8]) && j.ends_with(&[0xFF, 0xD9]));
                }
                Ok(Event::Skipped(_)) => {}
                Err(_) => break,
            }
        }
    }

    /// However the bytes arrive (the reader's buffer size), the events are the same.
    #[test]
    fn events_do_not_depend_on_how_the_bytes_arrive(sizes in proptest::collection::vec(4usize..400, 1..6), capacity in 1usize..100) {
        let mut s = HEAD.as_bytes().to_vec();
        for (i, &n) in sizes.iter().enumerate() {
            s.extend(part("frame", "image/jpeg", &jpeg(n, i as u8), Some(n)));
        }
        let (a, _) = events(&s, capacity, 1 << 16);
        let (b, _) = events(&s, 1 << 16, 1 << 16);
        prop_assert_eq!(a.len(), sizes.len());
        prop_assert_eq!(a, b);
    }
}

#[test]
fn the_client_reconnects_when_the_server_comes_back_and_counts_the_gap() {
    let server = MjpegServer::bind("127.0.0.1:0").unwrap();
    let addr = server.local_addr();
    let config = ClientConfig {
        url: HttpUrl::parse(&format!("http://{addr}/stream")).unwrap(),
        reconnect: Duration::from_millis(20),
        max_backoff: Duration::from_millis(200),
        timeout: Duration::from_millis(500),
        max_part_bytes: 1 << 20,
    };
    let stop = Arc::new(AtomicBool::new(false));
    let publisher = |server: Arc<MjpegServer>, stop: Arc<AtomicBool>| {
        std::thread::spawn(move || {
            let mut i = 0u8;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                server.publish(Arc::new(jpeg(2000, i)), SystemTime::now());
                i = i.wrapping_add(1);
                std::thread::sleep(Duration::from_millis(10));
            }
        })
    };
    let server = Arc::new(server);
    let feed_stop = Arc::new(AtomicBool::new(false));
    let feed = publisher(server.clone(), feed_stop.clone());
    let mut client = MjpegClient::new(config);
    let mut frames = 0;
    while frames < 5 {
        match client.next(&stop) {
            Some(ClientEvent::Frame(p, _)) => {
                assert_eq!(p.jpeg.len(), 2000);
                assert!(p.timestamp.is_some());
                frames += 1;
            }
            other => panic!("expected frames, got {other:?}"),
        }
    }
    // The server goes away: the stream is lost.
    feed_stop.store(true, std::sync::atomic::Ordering::Relaxed);
    feed.join().unwrap();
    drop(Arc::into_inner(server).expect("the feed let the server go"));
    let lost = loop {
        match client.next(&stop) {
            Some(ClientEvent::Frame(..)) => continue,
            Some(ClientEvent::Lost(why)) => break why,
            other => panic!("expected the loss, got {other:?}"),
        }
    };
    assert!(!lost.is_empty());
    // It comes back on the same port after 300 ms.
    let restore = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(300));
        let server = Arc::new(MjpegServer::bind(&addr.to_string()).unwrap());
        let stop = Arc::new(AtomicBool::new(false));
        let feed = publisher(server.clone(), stop.clone());
        (server, stop, feed)
    });
    let down = match client.next(&stop) {
        Some(ClientEvent::Reconnected { down }) => down,
        other => panic!("expected the reconnection, got {other:?}"),
    };

    assert!(down >= Duration::from_millis(250), "down {down:?}");
    assert!(matches!(client.next(&stop), Some(ClientEvent::Frame(..))));
    let counts = client.counts();
    assert_eq!(counts.lost, 1);
    assert!(counts.failed_attempts >= 1, "{counts:?}");
    assert!(counts.frames >= 6);
    assert_eq!(counts.down, down);
    let (_server, feed_stop, feed) = restore.join().unwrap();
    feed_stop.store(true, std::sync::atomic::Ordering::Relaxed);
    feed.join().unwrap();
    // Stopping ends the client's waits.
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
}
