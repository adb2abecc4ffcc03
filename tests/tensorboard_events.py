"""Reading TensorBoard event files back in tests."""

import struct


def tensorboard_tags(directory) -> set[str]:
    """Scalar tags in the TensorBoard event files under ``directory`` (TFRecord framing)."""
    from tensorboardX.proto import event_pb2

    tags = set()
    for path in directory.glob("events.out.tfevents.*"):
        data = path.read_bytes()
        offset = 0
        while offset < len(data):
            (length,) = struct.unpack("<Q", data[offset : offset + 8])
            event = event_pb2.Event.FromString(data[offset + 12 : offset + 12 + length])
            tags.update(v.tag for v in event.summary.value)
            offset += 12 + length + 4
    return tags
