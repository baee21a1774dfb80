"""Core contracts: data types, interfaces and errors shared by every component."""
