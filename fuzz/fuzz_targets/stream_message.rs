#![no_main]
//! `loopd::fuzz::stream_message` under libFuzzer.
libfuzzer_sys::fuzz_target!(|data: &[u8]| loopd::fuzz::stream_message(data));
