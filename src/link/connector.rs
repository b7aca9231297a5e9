//! How the link actor opens its byte stream: the [`Connector`] trait, the
//! [`SerialConnector`] for the central's USB port or the simulator's pty, and the
//! [`ChannelConnector`] that hands out in-memory streams (tests, in-process sim).
//!
//! It only opens streams: it must not read, write or interpret them.

use std::future::Future;
use std::io;
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite};
use tokio::sync::mpsc;

/// How the actor opens its byte stream; tests hand out in-memory duplexes.
pub trait Connector: Send + Sync + 'static {
    type Stream: AsyncRead + AsyncWrite + Unpin + Send + 'static;
    /// Opens the stream (the port); may wait.
    fn connect(&mut self) -> impl Future<Output = io::Result<Self::Stream>> + Send;
    /// What is being opened, for logs and status.
    fn describe(&self) -> String;
}

/// Opens a serial port (USB CDC of the central, or a pty) with tokio-serial.
#[derive(Debug, Clone)]
pub struct SerialConnector {
    pub path: String,
    pub baud: u32,
}

impl Connector for SerialConnector {
    type Stream = tokio_serial::SerialStream;

    fn connect(&mut self) -> impl Future<Output = io::Result<Self::Stream>> + Send {
        let (path, baud) = (self.path.clone(), self.baud);
        async move {
            use tokio_serial::SerialPortBuilderExt;
            tokio_serial::new(&path, baud)
                .timeout(Duration::from_millis(50))
                .open_native_async()
                .map_err(|e| io::Error::other(format!("cannot open {path}: {e}")))
        }
    }

    fn describe(&self) -> String {
        format!("{} @ {} baud", self.path, self.baud)
    }
}

/// Hands out the streams sent on a channel, one per connection (tests, and the
/// in-process simulator when it reconnects).
pub struct ChannelConnector<S> {
    rx: mpsc::Receiver<S>,
    name: String,
}

impl<S> ChannelConnector<S> {
    pub fn new(rx: mpsc::Receiver<S>, name: impl Into<String>) -> Self {
        Self {
            rx,
            name: name.into(),
        }
    }
}

impl<S: AsyncRead + AsyncWrite + Unpin + Send + 'static> Connector for ChannelConnector<S> {
    type Stream = S;

    async fn connect(&mut self) -> io::Result<S> {
        self.rx
            .recv()
            .await
            .ok_or_else(|| io::Error::new(io::ErrorKind::NotConnected, "no more streams"))
    }

    fn describe(&self) -> String {
        self.name.clone()
    }
}
