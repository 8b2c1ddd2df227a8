"""Scripted experts and the sharded, resumable dataset writer.

`generators.dataset` (format, writer, reader) imports no simulator, so the HPT trainer can read
datasets on a machine without any simulator installed.
"""
