"""Executors: where batch work runs. Methods and builders never start threads themselves."""

from visloc.engine.executor import Executor, LocalExecutor, create_executor, default_workers

__all__ = ["Executor", "LocalExecutor", "create_executor", "default_workers"]
