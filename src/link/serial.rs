//! Serial devices on plain threads, reopened when they disappear.

use super::*;

pub(super) type SharedPort = Arc<Mutex<Option<Box<dyn serialport::SerialPort>>>>;

/// Serial I/O on two plain threads (the `serialport` crate blocks): the
/// reader owns (re)opening the device; the writer writes through a clone of
/// the current handle. A device that disappears (USB autopilot rebooting)
/// is reopened every 0.5 s until it returns.
pub(super) fn serial_threads(
    path: String,
    baud: u32,
    mut queue: mpsc::UnboundedReceiver<Vec<u8>>,
    up: Arc<std::sync::atomic::AtomicBool>,
    mut handler: FrameHandler,
    stats: Arc<LinkStats>,
    stop: Arc<std::sync::atomic::AtomicBool>,
) -> Result<(), LinkError> {
    let writer_port: SharedPort = Arc::new(Mutex::new(None));
    let wp = writer_port.clone();
    let wstats = stats.clone();
    let wup = up.clone();
    std::thread::Builder::new()
        .name("serial-tx".into())
        .spawn(move || {
            while let Some(bytes) = queue.blocking_recv() {
                let mut guard = wp.lock().unwrap_or_else(|p| p.into_inner());
                let Some(port) = guard.as_mut() else {
                    wstats.tx_dropped.fetch_add(1, Ordering::Relaxed);
                    continue;
                };
                if let Err(e) = std::io::Write::write_all(port, &bytes) {
                    wstats.tx_errors.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(error = %e, "serial write failed; waiting for the device");
                    *guard = None;
                    wup.store(false, Ordering::Release);
                }
            }
        })
        .map_err(|source| LinkError::Io {
            what: "spawn serial writer".into(),
            source,
        })?;
    std::thread::Builder::new()
        .name("serial-rx".into())
        .spawn(move || {
            let mut reported = false;
            let mut buf = vec![0u8; 4096];
            while !stop.load(Ordering::Acquire) {
                let opened = serialport::new(&path, baud)
                    .timeout(Duration::from_millis(100))
                    .open()
                    .and_then(|p| p.try_clone().map(|w| (p, w)));
                let (mut port, wport) = match opened {
                    Ok(p) => p,
                    Err(e) => {
                        if !reported {
                            tracing::warn!(%path, error = %e, "cannot open serial device; retrying every 0.5 s");
                            reported = true;
                        }
                        std::thread::sleep(RECONNECT);
                        continue;
                    }
                };
                reported = false;
                tracing::info!(%path, baud, "serial device open");
                *writer_port.lock().unwrap_or_else(|p| p.into_inner()) = Some(wport);
                up.store(true, Ordering::Release);
                stats.connects.fetch_add(1, Ordering::Relaxed);
                let mut decoder = FrameDecoder::new();
                decoder.keep_unknown(true);
                let mut unknown = Vec::new();
                let mut tally = DecodeTally::default();
                while !stop.load(Ordering::Acquire) {
                    match port.read(&mut buf) {
                        Ok(0) => {
                            tracing::warn!(%path, "serial device closed; reopening");
                            break;
                        }
                        Ok(n) => {
                            let at = Instant::now();
                            stats.rx_bytes.fetch_add(n as u64, Ordering::Relaxed);
                            decoder.push(&buf[..n]);
                            while let Some(f) = decoder.next_frame() {
                                stats.rx_frames.fetch_add(1, Ordering::Relaxed);
                                // A thread of its own: nothing to yield to.
                                let _ = handler(f, at);
                            }
                            tally.update(&decoder, &stats);
                            stats.forward_unknown(&mut decoder, &mut unknown, true);
                        }
                        Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                        Err(e) => {
                            stats.rx_errors.fetch_add(1, Ordering::Relaxed);
                            tracing::warn!(%path, error = %e, "serial read failed; reopening");
                            break;
                        }
                    }
                }
                up.store(false, Ordering::Release);
                *writer_port.lock().unwrap_or_else(|p| p.into_inner()) = None;
                std::thread::sleep(RECONNECT);
            }
        })
        .map_err(|source| LinkError::Io {
            what: "spawn serial reader".into(),
            source,
        })?;
    Ok(())
}
