"""Byte-exact tests of the exciter driver against scripted exchanges (PyMeasure style)."""
import math

import pytest
import serial

from daq import DaqError, DeviceError, DeviceFault, DeviceTimeout, ExciterStatus, ProtocolError, open_exciter
from daq import exciter_protocol as P
from daq.exciter import BACKENDS
from daq.serial_exciter import SerialExciter
from daq.testing import SILENT, WRITE_FAILS, Delayed, Late, ScriptedConnection, expected_protocol

IDN = b"wbvlab,EXC-1,0042,1.0\n"

pytestmark = pytest.mark.timeout(20)


@pytest.mark.parametrize("call, script, result", [
    (lambda ex: ex.identify(), [(b"*IDN?\n", b"wbvlab,EXC-1,0042,1.0\n")], "wbvlab,EXC-1,0042,1.0"),
    (lambda ex: ex.reset(), [(b"*RST\n", b"OK\n")], None),
    (lambda ex: ex.clear(), [(b"*CLS\n", b"OK\n")], None),
    (lambda ex: ex.set_frequency(12.5), [(b"FREQ 12.500000\n", b"OK\n")], None),
    (lambda ex: ex.frequency(), [(b"FREQ?\n", b"12.500000\n")], 12.5),
    (lambda ex: ex.set_amplitude(0.25), [(b"VOLT 0.250000\n", b"OK\n")], None),
    (lambda ex: ex.amplitude(), [(b"VOLT?\n", b"0.250000\n")], 0.25),
    (lambda ex: ex.actual_amplitude(), [(b"VOLT:ACT?\n", b"0.125000\r\n")], 0.125),
    (lambda ex: ex.set_slew(1.5), [(b"VOLT:SLEW 1.500000\n", b"OK\n")], None),
    (lambda ex: ex.slew(), [(b"VOLT:SLEW?\n", b"1.500000\n")], 1.5),
    (lambda ex: ex.set_limit(4), [(b"VOLT:LIM 4.000000\n", b"OK\n")], None),
    (lambda ex: ex.limit(), [(b"VOLT:LIM?\n", b"4.000000\n")], 4.0),
    (lambda ex: ex.set_watchdog(1), [(b"SYST:WDOG 1.000000\n", b"OK\n")], None),
    (lambda ex: ex.set_watchdog(0), [(b"SYST:WDOG 0.000000\n", b"OK\n")], None),
    (lambda ex: ex.watchdog(), [(b"SYST:WDOG?\n", b"1.000000\n")], 1.0),
    (lambda ex: ex.output(True), [(b"OUTP ON\n", b"OK\n")], None),
    (lambda ex: ex.output(False), [(b"OUTP OFF\n", b"OK\n")], None),
    (lambda ex: ex.output_on(), [(b"OUTP?\n", b"1\n")], True),
    (lambda ex: ex.output_on(), [(b"OUTP?\n", b"0\n")], False),
    (lambda ex: ex.abort(), [(b"ABOR\n", b"OK\n")], None),
    (lambda ex: ex.errors(), [(b"SYST:ERR?\n", b'0,"No error"\n')], []),
    (lambda ex: ex.errors(), [(b"SYST:ERR?\n", b'-222,"Data out of range"\n'),
                              (b"SYST:ERR?\n", b'201,"Watchdog expired"\n'),
                              (b"SYST:ERR?\n", b'0,"No error"\n')],
     [(-222, "Data out of range"), (201, "Watchdog expired")]),
])
def test_every_method_byte_exact(call, script, result):
    with expected_protocol(script) as ex:
        assert call(ex) == result


def test_status_bits_decoded():
    with expected_protocol([(b"STAT?\n", b"3\n"), (b"STAT?\n", b"84\n")]) as ex:
        st = ex.status()
        assert (st.output_on, st.ramping, st.estop, st.tripped, st.raw) == (True, True, False, False, 3)
        assert st.fault() is None
        st = ex.status()  # 84 = ESTOP | WATCHDOG | TRIPPED
        assert (st.output_on, st.estop, st.overtravel, st.watchdog, st.tripped) == (False, True, False, True, True)


@pytest.mark.parametrize("bits, words", [(4 | 64, "E-stop"), (8 | 64, "over-travel"), (16 | 64, "watchdog"),
                                         (64, "tripped")])
def test_check_raises_device_fault_on_trips(bits, words):
    with expected_protocol([(b"STAT?\n", f"{bits}\n".encode())]) as ex:
        with pytest.raises(DeviceFault) as ei:
            ex.check()
    assert ei.value.status == ExciterStatus.from_bits(bits)
    assert words in str(ei.value) and "exciter" in str(ei.value) and "\n" not in str(ei.value)


def test_check_passes_saturated_but_healthy():
    with expected_protocol([(b"STAT?\n", b"33\n")]) as ex:
        st = ex.check()
    assert st.saturated and st.output_on and not st.tripped


def test_err_reply_raises_device_error_with_code():
    with expected_protocol([(b"VOLT 5.000000\n", b'ERR -222,"Data out of range"\n'),
                            (b"OUTP ON\n", b'ERR 205,"Output tripped; send *CLS"\n')]) as ex:
        with pytest.raises(DeviceError) as ei:
            ex.set_amplitude(5)
        assert (ei.value.code, ei.value.text) == (-222, "Data out of range")
        assert "VOLT 5.000000" in str(ei.value)
        with pytest.raises(DeviceError) as ei:
            ex.output(True)
        assert ei.value.code == 205


def test_silence_is_a_timeout_and_the_late_reply_is_not_taken_for_the_next():
    script = [(b"FREQ?\n", Late(b"10.000000\n")),   # answered only after the driver gave up
              (b"*IDN?\n", IDN),                     # resynchronising
              (b"VOLT?\n", b"0.500000\n")]
    with expected_protocol(script) as ex:
        with pytest.raises(DeviceTimeout) as ei:
            ex.frequency()
        assert "FREQ?" in str(ei.value) and "exciter" in str(ei.value)
        assert ex.amplitude() == 0.5      # not the late 10.0


def test_late_reply_for_a_setting_does_not_ack_the_next_query():
    script = [(b"OUTP OFF\n", Late(b"OK\n")), (b"*IDN?\n", IDN), (b"OUTP?\n", b"0\n")]
    with expected_protocol(script) as ex:
        with pytest.raises(DeviceTimeout):
            ex.output(False)
        assert ex.output_on() is False


def test_silence_partial_line_is_a_timeout():
    with expected_protocol([(b"STAT?\n", b"6"), (b"*IDN?\n", IDN), (b"STAT?\n", b"0\n")]) as ex:
        with pytest.raises(DeviceTimeout):
            ex.status()
        assert ex.status().raw == 0      # the partial "6" was discarded


@pytest.mark.parametrize("call, header, reply", [
    (lambda ex: ex.frequency(), b"FREQ?\n", b"ten\n"),
    (lambda ex: ex.frequency(), b"FREQ?\n", b"nan\n"),
    (lambda ex: ex.frequency(), b"FREQ?\n", b"OK\n"),
    (lambda ex: ex.set_frequency(10), b"FREQ 10.000000\n", b"10.000000\n"),
    (lambda ex: ex.output_on(), b"OUTP?\n", b"ON\n"),
    (lambda ex: ex.status(), b"STAT?\n", b"-1\n"),
    (lambda ex: ex.status(), b"STAT?\n", b"255\n"),
    (lambda ex: ex.errors(), b"SYST:ERR?\n", b"-222 Data out of range\n"),
    (lambda ex: ex.set_amplitude(1), b"VOLT 1.000000\n", b"ERR garbled\n"),
    (lambda ex: ex.identify(), b"*IDN?\n", b"\xff\xfe\n"),
    (lambda ex: ex.identify(), b"*IDN?\n", b"x" * 200 + b"\n"),
])
def test_garbled_replies_raise_protocol_error(call, header, reply):
    with expected_protocol([(header, reply)]) as ex:
        with pytest.raises(ProtocolError) as ei:
            call(ex)
    assert "exciter" in str(ei.value) and "\n" not in str(ei.value)


def test_error_queue_that_never_empties_is_a_protocol_error():
    script = [(b"SYST:ERR?\n", b'-100,"Command error"\n')] * (P.ERROR_QUEUE_DEPTH + 1)
    with expected_protocol(script) as ex:
        with pytest.raises(ProtocolError):
            ex.errors()


def test_write_failure_becomes_device_timeout_not_serial_exception():
    with expected_protocol([(b"FREQ?\n", WRITE_FAILS)]) as ex:
        with pytest.raises(DeviceTimeout) as ei:
            ex.frequency()
    assert not isinstance(ei.value, serial.SerialException) and "gone" in str(ei.value)


def test_abort_retries_then_succeeds():
    with expected_protocol([(b"ABOR\n", SILENT), (b"ABOR\n", b"OK\n")]) as ex:
        ex.abort()


def test_abort_after_a_garbled_reply_and_a_late_one():
    with expected_protocol([(b"ABOR\n", b"O\x00K\n"), (b"ABOR\n", b"OK\n")]) as ex:
        ex.abort()


def test_abort_falls_back_to_outp_off_and_still_raises():
    with expected_protocol([(b"ABOR\n", SILENT), (b"ABOR\n", b'ERR -113,"Undefined header"\n'),
                            (b"OUTP OFF\n", b"OK\n")]) as ex:
        with pytest.raises(DeviceTimeout) as ei:
            ex.abort()
    assert "ABOR not acknowledged" in str(ei.value)


def test_abort_raises_after_trying_everything_when_device_is_gone():
    with expected_protocol([(b"ABOR\n", WRITE_FAILS), (b"ABOR\n", WRITE_FAILS), (b"OUTP OFF\n", WRITE_FAILS)]) as ex:
        with pytest.raises(DaqError):
            ex.abort()


def test_out_of_range_arguments_are_refused_before_sending():
    with expected_protocol([]) as ex:
        for bad in (lambda: ex.set_frequency(0.1), lambda: ex.set_frequency(math.nan),
                    lambda: ex.set_amplitude(-1), lambda: ex.set_amplitude(11), lambda: ex.set_slew(0),
                    lambda: ex.set_watchdog(0.05), lambda: ex.set_limit(math.inf)):
            with pytest.raises(ValueError):
                bad()


def test_input_buffer_is_reset_before_every_request_and_after_timeouts():
    conn = ScriptedConnection([(b"FREQ?\n", SILENT), (b"*IDN?\n", IDN), (b"OUTP?\n", b"1\n")])
    ex = SerialExciter(connection=conn, timeout_s=0.02)
    with pytest.raises(DeviceTimeout):
        ex.frequency()
    assert conn.resets == 2            # before FREQ?, after its timeout
    assert ex.output_on() is True
    assert conn.resets == 4            # before *IDN? (resync) and before OUTP?
    ex.close()
    assert conn.closed
    with pytest.raises(DeviceTimeout):
        ex.frequency()                 # closed: a typed error, nothing written
    assert conn.written == [b"FREQ?\n", b"*IDN?\n", b"OUTP?\n"]


def test_over_real_pyserial_loop_url():
    """pyserial's loop:// echoes what is written: the driver reads its own request back, which
    is not an OK, so a setting fails with ProtocolError (proves the URL opens and lines flow)."""
    ex = open_exciter("loop://", timeout_s=0.2)
    try:
        assert ex.request("*IDN?") == "*IDN?"
        with pytest.raises(ProtocolError):
            ex.set_frequency(10)
    finally:
        ex.close()


def test_open_exciter_unknown_backend_and_bad_url():
    assert "serial" in BACKENDS
    with pytest.raises(ValueError):
        open_exciter("loop://", backend="nope")
    with pytest.raises(DeviceTimeout):
        open_exciter("/nonexistent/ttyUSB9")


def test_a_reply_arriving_after_the_next_request_is_discarded_by_resync():
    """The race: FREQ? times out, its reply comes just after the next request was written."""
    script = [(b"*IDN?\n", IDN),
              (b"FREQ?\n", Delayed(b"10.000000\n")),
              (b"*IDN?\n", IDN),                 # resync: the stale 10.000000 comes first
              (b"VOLT?\n", b"0.500000\n")]
    with expected_protocol(script) as ex:
        ex.identify()
        with pytest.raises(DeviceTimeout):
            ex.frequency()
        assert ex.amplitude() == 0.5


def test_resync_without_an_answer_is_a_timeout():
    with expected_protocol([(b"FREQ?\n", SILENT), (b"*IDN?\n", SILENT)]) as ex:
        with pytest.raises(DeviceTimeout):
            ex.frequency()
        with pytest.raises(DeviceTimeout) as ei:
            ex.frequency()
    assert "resynchronising" in str(ei.value)


def test_abort_does_not_wait_for_resync():
    with expected_protocol([(b"FREQ?\n", SILENT), (b"ABOR\n", b"OK\n")]) as ex:
        with pytest.raises(DeviceTimeout):
            ex.frequency()
        ex.abort()


class _PtyDevice:
    """A tiny line device behind a real pseudo-terminal (answers from a table, optionally late)."""

    def __init__(self, answers, delays=None):
        import os
        import threading
        import tty
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        tty.setraw(self.master)
        self.path = os.ttyname(self.slave)
        self.answers, self.delays = answers, delays or {}
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        import os
        import select
        import time
        buf = b""
        while not self.stop.is_set():
            r, _, _ = select.select([self.master], [], [], 0.02)
            if not r:
                continue
            try:
                buf += os.read(self.master, 256)
            except OSError:
                return
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                time.sleep(self.delays.get(line, 0))
                os.write(self.master, self.answers.get(line, b'ERR -113,"Undefined header"') + b"\n")

    def close_master(self):
        import os
        self.stop.set()
        self.thread.join(2)
        os.close(self.master)

    def close(self):
        import os
        if not self.stop.is_set():
            self.close_master()
        os.close(self.slave)


def test_over_a_real_pty_late_reply_is_not_taken_and_device_gone_is_typed():
    dev = _PtyDevice({b"*IDN?": IDN.strip(), b"FREQ?": b"10.000000", b"VOLT?": b"0.500000"},
                     delays={b"FREQ?": 0.6})
    ex = open_exciter(dev.path, timeout_s=0.3)    # late by 0.3 s, within the 1.2 s resync
    try:
        assert ex.identify() == IDN.strip().decode()
        with pytest.raises(DeviceTimeout):
            ex.frequency()
        assert ex.amplitude() == 0.5          # the late 10.000000 was discarded
        with pytest.raises(DeviceError) as ei:
            ex.request("BOGUS")
        assert ei.value.code == -113
        dev.close_master()                    # the device process dies
        with pytest.raises(DaqError) as ei:
            ex.amplitude()
        assert isinstance(ei.value, DeviceTimeout)
        with pytest.raises(DaqError):
            ex.abort()
    finally:
        ex.close()
        dev.close()
