"""The rig's services as the Rust side builds them (eha_bus): the iceoryx2 config with the
rig's prefix, the layout attribute required on every service and checked before opening, the
newest-sample boards and the publishers, shared by the controller runtime and the live reader.
"""

import ctypes
import os
import time

import iceoryx2 as iox

from . import messages

# The iceoryx2 prefix of a rig (the tests give each their own), as `eha` reads it.
PREFIX_ENV = "EHA_IOX2_PREFIX"

def config():
    config = iox.config.default()
    prefix = os.environ.get(PREFIX_ENV)
    if prefix:
        config.global_cfg.prefix = iox.FileName.new(prefix)
    return config


def verifier(cls):
    return iox.AttributeVerifier.new().require(
        iox.AttributeKey.new(messages.LAYOUT_KEY), iox.AttributeValue.new(cls.LAYOUT))


def existing_layout(config, service, pattern):
    """The layout attribute of service `service` of `pattern`, if it exists."""
    details = iox.Service.details(service, config, pattern, iox.ServiceType.Ipc)
    if details is None:
        return None
    values = details.attributes().key_values(iox.AttributeKey.new(messages.LAYOUT_KEY))
    return values[0].to_string() if values else f"an unknown layout (no {messages.LAYOUT_KEY})"


class LayoutMismatch(Exception):
    """The rig's service was made by a build with another layout of the message."""


def check_layout(config, service, cls, pattern):
    theirs = existing_layout(config, service, pattern)
    if theirs is not None and theirs != cls.LAYOUT:
        raise LayoutMismatch(
            f"layout mismatch on {service.to_string()}: this program sends {cls.LAYOUT}, the "
            f"running rig uses {theirs}; regenerate eha_rig.messages from the rig's build "
            f"(eha messages --python)")


def board(node, config, service, cls):
    """The blackboard of `cls` (`sensor`, `channels/names`), opened, or created by whichever
    side comes first, with the layout attribute either way."""
    check_layout(config, service, cls, iox.MessagingPattern.Blackboard)
    key = iox.AttributeKey.new(messages.LAYOUT_KEY)
    value = iox.AttributeValue.new(cls.LAYOUT)
    last = None
    for _ in range(1000):
        try:
            return (node.service_builder(service).blackboard_opener(ctypes.c_uint64)
                    .max_readers(messages.MAX_SUBSCRIBERS).max_nodes(messages.MAX_NODES)
                    .open_with_attributes(verifier(cls)))
        except Exception as e:
            if "DoesNotExist" not in str(e) and "IsMarkedForDestruction" not in str(e):
                raise
        try:
            return (node.service_builder(service).blackboard_creator(ctypes.c_uint64)
                    .max_readers(messages.MAX_SUBSCRIBERS).max_nodes(messages.MAX_NODES)
                    .add(ctypes.c_uint64(messages.NEWEST), cls())
                    .create_with_attributes(iox.AttributeSpecifier.new().define(key, value)))
        except Exception as e:
            last = e
            if "AlreadyExists" not in str(e) and "IsBeingCreated" not in str(e):
                raise
        time.sleep(0.001)
    raise last


def _queue(node, config, service, cls):
    """The publish-subscribe service of `cls`, opened or created with the rig's settings after
    the layout check."""
    check_layout(config, service, cls, iox.MessagingPattern.PublishSubscribe)
    return (node.service_builder(service).publish_subscribe(cls)
            .max_publishers(messages.MAX_PUBLISHERS)
            .max_subscribers(messages.MAX_SUBSCRIBERS)
            .max_nodes(messages.MAX_NODES).history_size(0)
            .subscriber_max_buffer_size(cls.QUEUE).subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(False)
            .open_or_create_with_attributes(verifier(cls)))


def publisher(node, config, service, cls, lossless):
    """A publisher of `cls` with the rig's service settings. Lossless (lockstep) waits for a
    full queue of the log's readers; otherwise a full queue drops, and the loop never waits."""
    queue = _queue(node, config, service, cls)
    strategy = (iox.BackpressureStrategy.RetryUntilDelivered if lossless
                else iox.BackpressureStrategy.DiscardData)
    return queue, queue.publisher_builder().backpressure_strategy(strategy).create()


def subscriber(node, config, service, cls, buffer):
    """A best-effort subscriber of `cls` (the port name tells lockstep publishers never to wait
    for it): a reader beside the rig can fall behind, and loses samples then, never a tick."""
    queue = _queue(node, config, service, cls)
    port = (queue.subscriber_builder().buffer_size(max(1, min(buffer, cls.QUEUE)))
            .name(iox.PortName.new("best-effort")).create())
    return queue, port


def node(config):
    return (iox.NodeBuilder.new().config(config)
            .signal_handling_mode(iox.SignalHandlingMode.Disabled)
            .create(iox.ServiceType.Ipc))


def service(rig_id, topic):
    return iox.ServiceName.new(messages.service_name(rig_id, topic))
