//! The host side of the bridge: the UARTE to the PC's USB-UART, as two byte
//! streams. Owns the UARTE; it must not interpret the bytes.

use embassy_nrf::buffered_uarte::{BufferedUarteRx, BufferedUarteTx};

use super::ble::{HOST_TO_ROBOT, ROBOT_TO_HOST};

/// Host -> robot: everything read from the UART goes into `HOST_TO_ROBOT`.
/// If the BLE side is slower than the host, the pipe back-pressures the UART
/// reader (the UARTE ring buffer then fills and the host's writes block in its
/// own driver rather than bytes vanishing here).
pub async fn host_to_robot(mut rx: BufferedUarteRx<'_>) -> ! {
    let mut buf = [0u8; 64];
    loop {
        match rx.read(&mut buf).await {
            Ok(n) => {
                let mut done = 0;
                while done < n {
                    done += HOST_TO_ROBOT.write(&buf[done..n]).await;
                }
            }
            // Framing/overrun errors: the bytes are gone; the protocol decoder on
            // the robot drops the damaged frame and counts it.
            Err(_) => {}
        }
    }
}

/// Robot -> host: everything the robot sent goes out of the UART.
pub async fn robot_to_host(mut tx: BufferedUarteTx<'_>) -> ! {
    let mut buf = [0u8; 64];
    loop {
        let n = ROBOT_TO_HOST.read(&mut buf).await;
        let mut done = 0;
        while done < n {
            match tx.write(&buf[done..n]).await {
                Ok(w) => done += w,
                Err(_) => break,
            }
        }
    }
}
