//! Fuzzes `skyclock_timetags::fuzz::compact` (see fuzz/README.md).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| skyclock_timetags::fuzz::compact(data));
