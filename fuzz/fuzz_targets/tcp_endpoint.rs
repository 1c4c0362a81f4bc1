//! The TCP ground-station endpoint (`tcpin`, ground::tcp) over a real
//! loopback connection: a client writes the input in chunks of sizes the
//! input picks, then closes; every frame the endpoint hands to the router
//! is one whole frame (its length as its header says), no more frames than
//! the bytes can hold, and the client is forgotten once it has gone (the
//! endpoint's state returns to empty). Never a panic. One runtime and one
//! endpoint serve every input.
#![no_main]
use libfuzzer_sys::fuzz_target;
use quadapt::ground::tcp::{TcpEndpoint, TcpFrame, TcpLimits};
use std::sync::atomic::Ordering;
use std::sync::{Mutex, OnceLock};
use tokio::io::AsyncWriteExt;
use tokio::sync::mpsc;

struct World {
    rt: tokio::runtime::Runtime,
    ep: TcpEndpoint,
    rx: Mutex<mpsc::Receiver<TcpFrame>>,
}

fn world() -> &'static World {
    static W: OnceLock<World> = OnceLock::new();
    W.get_or_init(|| {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        let limits = TcpLimits {
            max_clients: 4,
            rx_queue: 64,
            admit_on_connect: false,
        };
        let (ep, rx) = rt
            .block_on(TcpEndpoint::open("127.0.0.1:0".parse().unwrap(), true, limits))
            .unwrap();
        World { rt, ep, rx: Mutex::new(rx) }
    })
}

fuzz_target!(|data: &[u8]| {
    let w = world();
    let addr = w.ep.local_addr().unwrap();
    let mut rx = w.rx.lock().unwrap();
    w.rt.block_on(async {
        let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
        let (cuts, bytes) = data.split_at(data.len().min(4));
        let mut rest = bytes;
        let mut c = 0;
        let mut got = Vec::new();
        while !rest.is_empty() {
            let n = (cuts.get(c).copied().unwrap_or(255) as usize).max(1).min(rest.len());
            c += 1;
            let _ = s.write_all(&rest[..n]).await;
            rest = &rest[n..];
            // Drain as the router does, so that backpressure never stalls the writer.
            while let Ok(f) = rx.try_recv() {
                got.push(f);
            }
            tokio::task::yield_now().await;
        }
        let _ = s.shutdown().await;
        drop(s);
        // Until the endpoint has seen the client go.
        loop {
            while let Ok(f) = rx.try_recv() {
                got.push(f);
            }
            if w.ep.stats().peers.load(Ordering::Relaxed) == 0 {
                break;
            }
            tokio::time::sleep(std::time::Duration::from_micros(100)).await;
        }
        while let Ok(f) = rx.try_recv() {
            got.push(f);
        }
        assert!(got.len() <= bytes.len() / 8, "{} frames from {} bytes", got.len(), bytes.len());
        for f in got {
            let raw = f.frame.raw();
            let (hdr, signed) = if raw[0] == 0xFD { (10, raw[2] & 1 != 0) } else { (6, false) };
            assert!(raw[0] == 0xFD || raw[0] == 0xFE, "{raw:02x?}");
            assert_eq!(raw.len(), hdr + raw[1] as usize + 2 + if signed { 13 } else { 0 }, "{raw:02x?}");
        }
    });
});
