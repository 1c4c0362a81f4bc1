//! The TCP ground-station endpoint (`tcpin`, ground::tcp) over real
//! loopback connections: a client writes the input in chunks of sizes the
//! input picks (the frame reader's framing across reads); every frame the
//! endpoint hands to the router is one whole frame (its length as its header
//! says), no more frames than the bytes can hold. Never a panic.
//!
//! What makes it fast: one runtime, one endpoint and one client connection
//! serve every input. An input ends with 300 zero bytes (longer than the
//! largest frame, and no start byte: every frame the input began is then
//! complete or refused, so the decoder carries nothing into the next input)
//! and a marker, a frame of an id outside the dialect stamped with the
//! input's number: the endpoint hands unknown frames over after the known
//! ones of the same read, so the marker is the last frame of its input.
//!
//! Inputs whose first byte is 0xA5 also exercise the rest of the endpoint:
//! the frames to the client (admitted by the number the marker came with,
//! then the input's bytes sent to it and read back whole), the client cap
//! (as many more connections as the cap, the last one closed at once and
//! counted) and the forgetting (every connection closed: the endpoint's
//! state returns to empty; a new client serves the next input).
#![no_main]
use libfuzzer_sys::fuzz_target;
use quadapt::ground::AnyFrame;
use quadapt::ground::tcp::{TcpEndpoint, TcpFrame, TcpLimits};
use std::sync::atomic::Ordering;
use std::sync::{Mutex, OnceLock};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::sync::mpsc;

const MAX_CLIENTS: usize = 4;
const FLUSH: [u8; 300] = [0; 300];
/// A message id outside the common dialect.
const MARKER_ID: u32 = 0x7A_7A7A;

struct World {
    rt: tokio::runtime::Runtime,
    ep: TcpEndpoint,
    state: Mutex<State>,
}

struct State {
    rx: mpsc::Receiver<TcpFrame>,
    client: Option<TcpStream>,
    inputs: u32,
}

fn world() -> &'static World {
    static W: OnceLock<World> = OnceLock::new();
    W.get_or_init(|| {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        let limits = TcpLimits {
            max_clients: MAX_CLIENTS,
            rx_queue: 64,
            admit_on_connect: false,
        };
        let (ep, rx) = rt
            .block_on(TcpEndpoint::open("127.0.0.1:0".parse().unwrap(), true, limits))
            .unwrap();
        World {
            rt,
            ep,
            state: Mutex::new(State {
                rx,
                client: None,
                inputs: 0,
            }),
        }
    })
}

/// A MAVLink 2 frame of [`MARKER_ID`] with `n` as its payload (no checksum
/// is checked on an id the dialect lacks).
fn marker(n: u32) -> Vec<u8> {
    let mut f = vec![0xFD, 4, 0, 0, 0, 77, 77];
    f.extend_from_slice(&MARKER_ID.to_le_bytes()[..3]);
    f.extend_from_slice(&n.to_le_bytes());
    f.extend_from_slice(&[0, 0]);
    f
}

/// The number a marker frame carries.
fn marker_number(f: &TcpFrame) -> Option<u32> {
    let raw = f.frame.raw();
    let m = marker(0);
    let ours = matches!(&f.frame, AnyFrame::Unknown(_)) && raw.len() == m.len() && raw[..10] == m[..10];
    ours.then(|| u32::from_le_bytes([raw[10], raw[11], raw[12], raw[13]]))
}

fn check_whole(raw: &[u8]) {
    assert!(raw[0] == 0xFD || raw[0] == 0xFE, "{raw:02x?}");
    let (hdr, signed) = if raw[0] == 0xFD { (10, raw[2] & 1 != 0) } else { (6, false) };
    assert_eq!(raw.len(), hdr + raw[1] as usize + 2 + if signed { 13 } else { 0 }, "{raw:02x?}");
}

async fn connect(w: &World) -> TcpStream {
    let s = TcpStream::connect(w.ep.local_addr().unwrap()).await.unwrap();
    s.set_nodelay(true).unwrap();
    s
}

/// Until the endpoint's client count is `n`.
async fn peers_become(w: &World, n: u64) {
    while w.ep.stats().peers.load(Ordering::Relaxed) != n {
        tokio::task::yield_now().await;
    }
}

fuzz_target!(|data: &[u8]| {
    let w = world();
    let mut st = w.state.lock().unwrap();
    let st = &mut *st;
    st.inputs = st.inputs.wrapping_add(1);
    let n = st.inputs;
    w.rt.block_on(async {
        if st.client.is_none() {
            st.client = Some(connect(w).await);
            peers_become(w, 1).await;
        }
        let s = st.client.as_mut().unwrap();
        let (cuts, bytes) = data.split_at(data.len().min(4));
        let mut rest = bytes;
        let mut c = 0;
        while !rest.is_empty() {
            let k = (cuts.get(c).copied().unwrap_or(255) as usize).max(1).min(rest.len());
            c += 1;
            s.write_all(&rest[..k]).await.unwrap();
            rest = &rest[k..];
            // Lets the endpoint read this chunk on its own before the next.
            tokio::task::yield_now().await;
        }
        s.write_all(&FLUSH).await.unwrap();
        s.write_all(&marker(n)).await.unwrap();
        // The router's side, draining only now: with more than 64 frames in
        // the input the endpoint has waited on its full queue (backpressure).
        let mut got = Vec::new();
        let mut resent = false;
        let client = loop {
            // A read holding more unknown frames than the decoder keeps
            // (codec::mavlink::MAX_PENDING) loses the marker with them: sent again.
            let Ok(f) = tokio::time::timeout(std::time::Duration::from_millis(20), st.rx.recv()).await else {
                s.write_all(&marker(n)).await.unwrap();
                resent = true;
                continue;
            };
            let f = f.expect("the endpoint's queue closed");
            match marker_number(&f) {
                Some(m) if m == n => break f.client,
                // One sent again by an input before, that came after all.
                Some(m) if m < n => {}
                _ => got.push(f),
            }
        };
        assert!(got.len() <= bytes.len() / 8 + 1, "{} frames from {} bytes", got.len(), bytes.len());
        for f in &got {
            assert_eq!(f.client, client, "a frame from another client");
            check_whole(f.frame.raw());
        }
        if !resent {
            assert_eq!(
                st.rx.try_recv().ok().map(|f| f.frame.raw().to_vec()),
                None,
                "a frame after the marker"
            );
        }
        if cuts.first() != Some(&0xA5) {
            return;
        }
        // Sent to once admitted: the input's bytes come back whole, in order.
        let out = &bytes[..bytes.len().min(280)];
        w.ep.learn_peer(77, 77, client);
        w.ep.admit_client(client);
        if !out.is_empty() {
            w.ep.send_to(out, (77, 77));
            let mut back = vec![0u8; out.len()];
            s.read_exact(&mut back).await.unwrap();
            assert_eq!(back, out);
        }
        // The cap: MAX_CLIENTS - 1 more are served, the next is closed at once.
        let refused_before = w.ep.stats().peers_refused.load(Ordering::Relaxed);
        let mut more = Vec::new();
        for _ in 0..MAX_CLIENTS - 1 {
            more.push(connect(w).await);
        }
        peers_become(w, MAX_CLIENTS as u64).await;
        let mut extra = connect(w).await;
        let mut b = [0u8; 1];
        assert_eq!(extra.read(&mut b).await.unwrap_or(0), 0, "a client beyond the cap was served");
        assert_eq!(w.ep.stats().peers_refused.load(Ordering::Relaxed), refused_before + 1);
        // Every client gone: forgotten, and nothing sent to a client is left.
        drop((extra, more, st.client.take()));
        peers_become(w, 0).await;
        let sent = w.ep.stats().tx_frames.load(Ordering::Relaxed);
        w.ep.send_to(&marker(n), (77, 77));
        assert_eq!(w.ep.stats().tx_frames.load(Ordering::Relaxed), sent, "sent to a client gone");
    });
});
