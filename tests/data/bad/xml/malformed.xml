<!-- expect: malformed.xml:4: malformed XML: mismatched tag -->
<scene version="3.0.0">
<shape type="obj">
</scene>
