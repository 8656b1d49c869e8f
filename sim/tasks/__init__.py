"""The four tasks by name (names from schema.TASKS)."""
from sim.tasks.book import BookTask
from sim.tasks.card import CardTask
from sim.tasks.plug import PlugTask
from sim.tasks.usb import UsbTask

TASKS = {"plug": PlugTask, "usb": UsbTask, "card": CardTask, "book": BookTask}
