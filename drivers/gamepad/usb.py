"""Xbox pads that are not HID-class, read over libusb with pyusb: wired Xbox 360 (XInput) and Xbox One (GIP).

Both speak a vendor-specific protocol on an interrupt endpoint of a vendor-class interface, so hidapi never sees
them. They are found by that interface's class triple, whoever made the pad:

- XInput: class 0xFF, subclass 0x5D, protocol 0x01; 20-byte input messages on the interrupt IN endpoint.
- GIP: class 0xFF, subclass 0x47, protocol 0xD0; the pad sends input (message 0x20) only after the host powers it
  on with ``05 20 <seq> 01 00``, and Bluetooth-era firmware repeats its guide-button message until acknowledged.

The parsing of their bytes is :class:`~.reports.XInputParser` / :class:`~.reports.GipParser`,
and the same mapping applies. On Linux the kernel's xpad driver usually owns these pads; the evdev source reads
them there, and this module detaches the kernel driver only when asked to read them directly.

The transport is the hardware boundary: :class:`UsbTransport` is what tests replace.
"""

from __future__ import annotations

import errno
import logging
from dataclasses import dataclass
from typing import Any, Protocol

from onmodel.drivers.gamepad.reports import GIP_GUIDE, GipParser, XInputParser
from onmodel.drivers.gamepad.source import PacketSource
from onmodel.errors import DeviceError

log = logging.getLogger(__name__)

XINPUT_INTERFACE = (0xFF, 0x5D, 0x01)
GIP_INTERFACE = (0xFF, 0x47, 0xD0)
#: GIP: the option bit asking the host to acknowledge a message.
GIP_OPT_ACK = 0x10


def gip_power_on(seq: int) -> bytes:
    """The GIP message that starts a pad sending input."""
    return bytes((0x05, 0x20, seq & 0xFF, 0x01, 0x00))


def gip_ack(message: bytes) -> bytes:
    """The GIP acknowledgement of ``message`` (same sequence number; it names the acknowledged command)."""
    return bytes((0x01, 0x20, message[2], 0x09, 0x00, message[0], 0x20, message[3], 0, 0, 0, 0, 0))


class UsbTransport(Protocol):
    """An interrupt IN/OUT endpoint pair on a claimed interface."""

    def read(self, size: int, timeout_ms: int) -> bytes | None:
        """One transfer within ``timeout_ms``, else None. DeviceError when the pad went away."""
        ...

    def write(self, data: bytes) -> None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class UsbPadInfo:
    """A vendor-class Xbox pad found on the bus."""

    vendor_id: int
    product_id: int
    protocol: str  # "xinput" or "gip"
    bus: int
    address: int
    interface: int
    product: str = ""

    @property
    def ids(self) -> str:
        return f"{self.vendor_id:04x}:{self.product_id:04x}"

    @property
    def model(self) -> str:
        return self.product or ("Xbox 360 pad" if self.protocol == "xinput" else "Xbox One pad")


class UsbSource(PacketSource):
    """A vendor-class pad over a transport: XInput messages, or GIP with its power-on and acknowledgements."""

    def __init__(self, transport: UsbTransport, info: UsbPadInfo) -> None:
        parser = XInputParser() if info.protocol == "xinput" else GipParser()
        super().__init__(parser, f"{info.model} ({info.ids}) via libusb, {parser.layout} protocol")
        self.info = info
        self._transport = transport
        self._seq = 0
        if info.protocol == "gip":
            try:
                self._send(gip_power_on)
            except DeviceError:
                transport.close()
                raise

    def _send(self, build: Any) -> None:
        self._transport.write(build(self._seq))
        self._seq = (self._seq + 1) & 0xFF

    def _read_packet(self, timeout_ms: int) -> bytes | None:
        return self._transport.read(64, timeout_ms)

    def _on_packet(self, packet: bytes) -> None:
        if self.info.protocol == "gip" and len(packet) >= 4 and packet[0] == GIP_GUIDE and packet[1] & GIP_OPT_ACK:
            self._transport.write(gip_ack(packet))

    def _close(self) -> None:
        self._transport.close()


# -- pyusb ---------------------------------------------------------------------------------------------------------


def _pyusb_core() -> Any:
    import usb.core

    return usb.core


def find_usb_pads(usb_core: Any = None) -> list[UsbPadInfo]:
    """Connected XInput and GIP pads (empty when pyusb has no libusb backend)."""
    usb_core = usb_core or _pyusb_core()
    try:
        devices = list(usb_core.find(find_all=True))
    except (ValueError, OSError) as err:  # usb.core.NoBackendError (a ValueError): no libusb on this system
        log.debug("pyusb: cannot list USB devices: %s", err)
        return []
    pads = []
    for dev in devices:
        found = _vendor_interface(dev)
        if found is not None:
            protocol, number = found
            pads.append(UsbPadInfo(dev.idVendor, dev.idProduct, protocol, dev.bus, dev.address, number))
    return pads


def _vendor_interface(dev: Any) -> tuple[str, int] | None:
    """(protocol, interface number) of a device's first XInput or GIP interface."""
    for cfg in dev:
        for intf in cfg:
            triple = (intf.bInterfaceClass, intf.bInterfaceSubClass, intf.bInterfaceProtocol)
            if intf.bAlternateSetting == 0 and triple in (XINPUT_INTERFACE, GIP_INTERFACE):
                return ("xinput" if triple == XINPUT_INTERFACE else "gip"), intf.bInterfaceNumber
    return None


class PyUsbTransport:
    """The interrupt endpoints of one pad's vendor interface, claimed through pyusb (detaching a kernel driver)."""

    def __init__(self, info: UsbPadInfo, usb_core: Any = None, *, detach_kernel_driver: bool = True) -> None:
        import usb.util

        usb_core = usb_core or _pyusb_core()
        self._usb_core, self._util = usb_core, usb.util
        dev = usb_core.find(bus=info.bus, address=info.address)
        if dev is None:
            raise DeviceError(f"{info.model} ({info.ids}) is gone from bus {info.bus} address {info.address}")
        self._dev, self._intf_number = dev, info.interface
        try:
            try:
                held = dev.is_kernel_driver_active(info.interface)
            except NotImplementedError:  # not on this platform's backend
                held = False
            if held and not detach_kernel_driver:
                raise DeviceError(f"{info.model} ({info.ids}) is held by a kernel driver (xpad): read it through "
                                  "evdev, or pass --backend usb to detach the driver")
            if held:
                dev.detach_kernel_driver(info.interface)
            try:
                cfg = dev.get_active_configuration()
            except usb_core.USBError:
                dev.set_configuration()
                cfg = dev.get_active_configuration()
            usb.util.claim_interface(dev, info.interface)
        except usb_core.USBError as err:
            raise DeviceError(f"cannot claim {info.model} ({info.ids}): {err} "
                              "(on Linux: udev permissions on /dev/bus/usb, or the xpad driver holds it)") from err
        try:
            intf = cfg[(info.interface, 0)]
            self._in = self._endpoint(intf, usb.util.ENDPOINT_IN)
            self._out = self._endpoint(intf, usb.util.ENDPOINT_OUT)
        except (DeviceError, usb_core.USBError, KeyError) as err:
            self.close()
            raise DeviceError(f"{info.model} ({info.ids}): no usable interrupt endpoints: {err}") from err

    def _endpoint(self, intf: Any, direction: int) -> Any:
        util = self._util
        ep = util.find_descriptor(intf, custom_match=lambda e: util.endpoint_direction(e.bEndpointAddress) == direction
                                  and util.endpoint_type(e.bmAttributes) == util.ENDPOINT_TYPE_INTR)
        if ep is None:
            raise DeviceError(f"interface {self._intf_number} has no interrupt endpoint in that direction")
        return ep

    def read(self, size: int, timeout_ms: int) -> bytes | None:
        try:
            # pyusb reads 0 as "wait for ever": the shortest real wait stands in for a poll.
            return bytes(self._in.read(size, timeout=max(timeout_ms, 1)))
        except self._usb_core.USBTimeoutError:
            return None
        except self._usb_core.USBError as err:
            if err.errno == errno.ETIMEDOUT:
                return None
            raise DeviceError(f"USB read failed (unplugged?): {err}") from err

    def write(self, data: bytes) -> None:
        try:
            self._out.write(data, timeout=500)
        except self._usb_core.USBError as err:
            raise DeviceError(f"USB write failed (unplugged?): {err}") from err

    def close(self) -> None:
        try:
            self._util.release_interface(self._dev, self._intf_number)
            self._util.dispose_resources(self._dev)
        except self._usb_core.USBError as err:
            log.debug("USB close: %s", err)

