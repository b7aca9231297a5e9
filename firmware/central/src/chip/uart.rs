//! The host side of the bridge: the UARTE to the PC's USB-UART, as two byte
//! streams ([`FROM_HOST`] in, [`TO_HOST`] out). Owns the UARTE; it must not
//! interpret the bytes (the bridge loop hands them to `Central`).

use embassy_nrf::buffered_uarte::{BufferedUarteRx, BufferedUarteTx};
use embassy_sync::blocking_mutex::raw::CriticalSectionRawMutex;
use embassy_sync::pipe::Pipe;

use super::config::{FROM_HOST_BYTES, TO_HOST_BYTES};

/// Bytes read from the host, for the bridge loop.
pub static FROM_HOST: Pipe<CriticalSectionRawMutex, FROM_HOST_BYTES> = Pipe::new();
/// Encoded frames for the host, written whole by the bridge loop.
pub static TO_HOST: Pipe<CriticalSectionRawMutex, TO_HOST_BYTES> = Pipe::new();

/// Host -> bridge. If the bridge falls behind, the pipe back-pressures this
/// reader and the UARTE's ring buffer absorbs the rest; an overrun there loses
/// bytes, which the decoder turns into one dropped (counted) frame.
pub async fn read_host(mut rx: BufferedUarteRx<'_>) -> ! {
    let mut buf = [0u8; 64];
    loop {
        // Framing/overrun errors: those bytes are gone; the decoder copes.
        if let Ok(n) = rx.read(&mut buf).await {
            let mut done = 0;
            while done < n {
                done += FROM_HOST.write(&buf[done..n]).await;
            }
        }
    }
}

/// Bridge -> host.
pub async fn write_host(mut tx: BufferedUarteTx<'_>) -> ! {
    let mut buf = [0u8; 64];
    loop {
        let n = TO_HOST.read(&mut buf).await;
        let mut done = 0;
        while done < n {
            match tx.write(&buf[done..n]).await {
                Ok(w) => done += w,
                Err(_) => break,
            }
        }
    }
}
