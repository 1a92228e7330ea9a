#![no_main]
//! `loopd::fuzz::depth_image` under libFuzzer.
libfuzzer_sys::fuzz_target!(|data: &[u8]| loopd::fuzz::depth_image(data));
