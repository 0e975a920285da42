"""The connection records that imunav's own bag readers hand to :mod:`._bag`.

The sequential (salvage) readers and the compiled ROS 1 reader both describe a topic the
way rosbags' ``Connection`` does (``id``, ``topic``, ``msgtype``, ``msgdef.format`` /
``msgdef.data``): the small part of it :mod:`._bag` reads. Kept here, below both readers,
so neither imports the other for it.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["_Conn", "_MsgDef"]


@dataclass
class _MsgDef:
    format: object
    data: str


@dataclass
class _Conn:
    id: int
    topic: str
    msgtype: str
    msgdef: _MsgDef
