//! AR.Drone AT command datagrams and navdata packets: parse, and what
//! parses encodes and parses again.
#![no_main]
use libfuzzer_sys::fuzz_target;
use quadapt::codec::ardrone::at::{encode_datagram, parse_datagram};
use quadapt::codec::ardrone::navdata::{encode_navdata, parse_navdata};

fuzz_target!(|data: &[u8]| {
    let ok: Vec<_> = parse_datagram(data).into_iter().filter_map(Result::ok).collect();
    if !ok.is_empty() {
        if let Ok(bytes) = encode_datagram(&ok) {
            let again = parse_datagram(&bytes);
            assert_eq!(again.len(), ok.len());
            assert!(again.iter().all(|r| r.is_ok()), "{again:?}");
        }
    }
    if let Ok(nav) = parse_navdata(data) {
        if let Ok(bytes) = encode_navdata(&nav) {
            assert!(parse_navdata(&bytes).is_ok());
        }
    }
});
