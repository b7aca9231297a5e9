//! The TOML configuration: schema, defaults and validation. Errors name the file,
//! line and key. It must not start anything.
