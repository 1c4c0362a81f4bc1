//! TCP: a client that reconnects (tcpout) or a server that vets its
//! client (tcpin); one byte-stream session at a time.

use super::*;

/// Serve one connected byte stream until it fails: frames in to the
/// handler, queued frames out.
/// One TCP session, after which the link is down; a lost peer is counted.
/// `Ok` means our send queue closed: the link itself is being dropped.
/// `vet`: how long an accepted client has to send a frame from the peer
/// (tcpin), else it is dropped so that the autopilot can connect.
pub(super) async fn session(
    stream: TcpStream,
    queue: &mut mpsc::UnboundedReceiver<Vec<u8>>,
    up: &std::sync::atomic::AtomicBool,
    handler: &mut FrameHandler,
    stats: &LinkStats,
    vet: Option<Duration>,
) -> std::io::Result<()> {
    let r = stream_session(stream, queue, up, handler, stats, vet).await;
    up.store(false, Ordering::Release);
    if r.is_err() {
        stats.rx_errors.fetch_add(1, Ordering::Relaxed);
    }
    r
}

pub(super) async fn stream_session(
    stream: TcpStream,
    queue: &mut mpsc::UnboundedReceiver<Vec<u8>>,
    up: &std::sync::atomic::AtomicBool,
    handler: &mut FrameHandler,
    stats: &LinkStats,
    vet: Option<Duration>,
) -> std::io::Result<()> {
    stream.set_nodelay(true)?;
    let vet_deadline = vet.map(|v| tokio::time::Instant::now() + v);
    let mut heard_peer = vet.is_none();
    let (mut rd, mut wr) = stream.into_split();
    let mut decoder = FrameDecoder::new();
    decoder.keep_unknown(true);
    let mut unknown = Vec::new();
    let mut tally = DecodeTally::default();
    let mut buf = vec![0u8; 4096];
    // Anything queued before this connection is stale.
    while queue.try_recv().is_ok() {
        stats.tx_dropped.fetch_add(1, Ordering::Relaxed);
    }
    // A client still being vetted hears nothing from us.
    up.store(heard_peer, Ordering::Release);
    stats.connects.fetch_add(1, Ordering::Relaxed);
    loop {
        tokio::select! {
            r = rd.read(&mut buf) => {
                let n = r?;
                if n == 0 {
                    return Err(std::io::Error::new(std::io::ErrorKind::UnexpectedEof, "peer closed the connection"));
                }
                let at = crate::clock::now();
                stats.rx_bytes.fetch_add(n as u64, Ordering::Relaxed);
                decoder.push(&buf[..n]);
                let mut urgent = false;
                while let Some(f) = decoder.next_frame() {
                    stats.rx_frames.fetch_add(1, Ordering::Relaxed);
                    let h = handler(f, at);
                    urgent |= h.urgent;
                    if h.from_peer && !heard_peer {
                        heard_peer = true;
                        up.store(true, Ordering::Release);
                    }
                }
                tally.update(&decoder, stats);
                // Unknown ids only from a client that is the autopilot.
                stats.forward_unknown(&mut decoder, &mut unknown, heard_peer);
                if urgent {
                    tokio::task::yield_now().await;
                }
            }
            _ = async { tokio::time::sleep_until(vet_deadline.expect("vetting")).await }, if !heard_peer => {
                stats.rx_foreign.fetch_add(1, Ordering::Relaxed);
                return Err(std::io::Error::new(
                    std::io::ErrorKind::PermissionDenied,
                    "no frame from the autopilot: dropping this client",
                ));
            }
            msg = queue.recv() => {
                match msg {
                    Some(bytes) => wr.write_all(&bytes).await?,
                    None => return Ok(()),
                }
            }
        }
    }
}

pub(super) async fn tcp_connect(
    addr: SocketAddr,
    mut queue: mpsc::UnboundedReceiver<Vec<u8>>,
    up: Arc<std::sync::atomic::AtomicBool>,
    mut handler: FrameHandler,
    stats: Arc<LinkStats>,
) {
    let mut reported = false;
    loop {
        match TcpStream::connect(addr).await {
            Ok(s) => {
                tracing::info!(%addr, "TCP connected");
                reported = false;
                match session(s, &mut queue, &up, &mut handler, &stats, None).await {
                    Ok(()) => return,
                    Err(e) => tracing::warn!(%addr, error = %e, "TCP link lost; reconnecting"),
                }
            }
            Err(e) => {
                if !reported {
                    tracing::warn!(%addr, error = %e, "TCP connect failed; retrying every 0.5 s");
                    reported = true;
                }
            }
        }
        tokio::time::sleep(RECONNECT).await;
    }
}

pub(super) async fn tcp_serve(
    listener: TcpListener,
    mut queue: mpsc::UnboundedReceiver<Vec<u8>>,
    up: Arc<std::sync::atomic::AtomicBool>,
    mut handler: FrameHandler,
    stats: Arc<LinkStats>,
) {
    loop {
        match listener.accept().await {
            Ok((s, from)) => {
                tracing::info!(%from, "TCP client connected");
                match session(s, &mut queue, &up, &mut handler, &stats, Some(TCP_VET)).await {
                    Ok(()) => return,
                    Err(e) => tracing::warn!(%from, error = %e, "TCP client lost; waiting for the next"),
                }
            }
            Err(e) => {
                stats.rx_errors.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(error = %e, "TCP accept failed");
                tokio::time::sleep(RECONNECT).await;
            }
        }
    }
}
