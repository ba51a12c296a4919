//! NUL-padded UTF-8 strings in fixed byte arrays, as C and Python clients read them.

/// Stores `value` in `dst`, truncated at a UTF-8 character boundary so that at least one
/// NUL terminator remains, and NUL-pads the rest. Returns `true` if nothing was cut off.
pub fn write_fixed_str(dst: &mut [u8], value: &str) -> bool {
    let capacity = dst.len().saturating_sub(1);
    let len = value.floor_char_boundary(capacity.min(value.len()));
    dst[..len].copy_from_slice(&value.as_bytes()[..len]);
    dst[len..].fill(0);
    len == value.len()
}

/// Reads the string up to the first NUL (or the end of `src`).
///
/// Bytes from a foreign writer that are not UTF-8 end the string at the last valid
/// character instead of failing: these fields are for humans.
pub fn read_fixed_str(src: &[u8]) -> &str {
    let end = src.iter().position(|&b| b == 0).unwrap_or(src.len());
    let bytes = &src[..end];
    match core::str::from_utf8(bytes) {
        Ok(s) => s,
        Err(e) => core::str::from_utf8(&bytes[..e.valid_up_to()]).unwrap_or_default(),
    }
}
