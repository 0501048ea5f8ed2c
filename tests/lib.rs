//! Helpers shared by the integration tests live in `integration/`; this library is empty on purpose.
