//! End-to-end tests: start the real `coalition` binary and talk to it as a client would.
