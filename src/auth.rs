//! The bearer token, checked one way everywhere a command can come in: the HTTP
//! guard ([`crate::http::guard`]), the live Foxglove server's WebSocket upgrade
//! ([`crate::foxglove_live`]) and Zenoh commands ([`crate::zenoh`]). The
//! comparison is `subtle`'s constant-time equality, so the time a refusal takes
//! says nothing about how much of a guess was right (only, as with any such
//! check, whether its length was).
//!
//! It holds no token and no HTTP types: callers pass the configured token and what
//! the request carried, and decide what a refusal looks like.

use subtle::ConstantTimeEq;

/// Whether `got` is the configured `expected` token, in constant time over their
/// contents.
pub fn same_secret(expected: &str, got: &str) -> bool {
    bool::from(expected.as_bytes().ct_eq(got.as_bytes()))
}

/// The credentials of an `Authorization` value `Bearer <token>`: the scheme in any
/// case, spaces or tabs around the token ignored; `None` for another scheme or
/// an empty token.
pub fn bearer_credentials(authorization: &str) -> Option<&str> {
    let (scheme, rest) = authorization.trim().split_once([' ', '\t'])?;
    scheme
        .eq_ignore_ascii_case("bearer")
        .then(|| rest.trim())
        .filter(|t| !t.is_empty())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_very_token_matches() {
        assert!(same_secret("s3cret", "s3cret"));
        for wrong in ["", "s3cre", "s3cret!", "S3cret", "s3creT", "x3cret"] {
            assert!(!same_secret("s3cret", wrong), "{wrong:?}");
        }
        assert!(!same_secret("", "x"));
    }

    #[test]
    fn bearer_credentials_take_any_case_and_spacing_and_nothing_else() {
        for ok in [
            "Bearer s3cret",
            "bearer s3cret",
            "BEARER  s3cret ",
            " Bearer\ts3cret",
        ] {
            assert_eq!(bearer_credentials(ok), Some("s3cret"), "{ok:?}");
        }
        for bad in [
            "Basic s3cret",
            "Bearer",
            "Bearer   ",
            "s3cret",
            "",
            "Bearers3cret",
        ] {
            assert_eq!(bearer_credentials(bad), None, "{bad:?}");
        }
    }
}
