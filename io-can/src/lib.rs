//! CAN codec and transports.
