<?xml version="1.0"?>
<html><body><p>not a robot</p></body></html>
