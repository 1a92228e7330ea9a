#![no_main]
//! `loopd::fuzz::image` under libFuzzer.
libfuzzer_sys::fuzz_target!(|data: &[u8]| loopd::fuzz::image(data));
